"""The exact response a sampled record of a held input sees (``aeframe.lti.held``,
``Model.frequency_response(..., sample_time=dt, input_hold=...)``).

References: an independent event-driven simulation written here (the held, delayed input
changes at its own instants; the state is integrated exactly between every change and sample by
``scipy.linalg.expm`` of ``[[A, B], [0, 0]] h``), the rectangle rule of its samples and the held
input's exact transform as a sum of pulse integrals; central finite differences; a noise-free
fd-mle fit of C2's phase-optimized multisine from trim at the planned sensor noise."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
import scipy.linalg

import aeframe
from aeframe.core.errors import InputError
from aeframe.lti.held import held_response, hold_factor
from aeframe.studies import design

OFFSET = {"zoh": 0.0, "zoh-mid": -0.5}


def event_record(A, B, C, D, u, dt, tau, hold):
    """Samples ``y(n dt)`` of the system driven by input *j* held at ``u[n, j]`` on
    ``[n dt + o + tau_j, (n + 1) dt + o + tau_j)`` (``o`` the hold's offset), zero before; an
    exact integration between the sorted instants of every input change and every sample (a
    change at a sample instant acts first: the held signal is right-continuous)."""
    n, m = A.shape[0], B.shape[1]
    N = u.shape[0]
    off = OFFSET[hold] * dt
    events = [(round(i * dt + off + tau[j], 12), 0, j, i) for j in range(m) for i in range(N)]
    events += [(round(i * dt, 12), 1, -1, i) for i in range(N)]
    events.sort(key=lambda e: (e[0], e[1]))
    x, uc, t, cache, ys = np.zeros(n), np.zeros(m), events[0][0], {}, []
    for te, kind, j, i in events:
        h = round(te - t, 12)
        if h > 0:
            if h not in cache:
                M = np.zeros((n + m, n + m))
                M[:n, :n], M[:n, n:] = A * h, B * h
                cache[h] = scipy.linalg.expm(M)
            E = cache[h]
            x = E[:n, :n] @ x + E[:n, n:] @ uc
        t = te
        if kind == 0:
            uc[j] = u[i, j]
        else:
            ys.append(C @ x + D @ uc)
    return np.array(ys)


def measured_response(A, B, C, D, dt, tau, hold, w, N=2600, seed=3):
    """``Y_rect / U_exact`` of one record per input: a random held sequence from rest that
    returns to zero and waits for the states to decay (so neither end leaks)."""
    rng = np.random.default_rng(seed)
    n_idx = np.arange(N)
    start = n_idx * dt + OFFSET[hold] * dt
    pulse = (np.exp(-1j * np.outer(w, start)) - np.exp(-1j * np.outer(w, start + dt))) / (
        1j * w[:, None])                                     # exact transform of each pulse
    kernel = dt * np.exp(-1j * np.outer(w, n_idx * dt))      # the outputs' rectangle rule
    H = np.empty((w.size, C.shape[0], B.shape[1]), dtype=complex)
    for j in range(B.shape[1]):
        u = np.zeros((N, B.shape[1]))
        u[10:1100, j] = rng.standard_normal(1090)
        y = event_record(A, B, C, D, u, dt, tau, hold)
        H[:, :, j] = (kernel @ y) / (pulse @ u[:, j])[:, None]
    return H


def continuous(A, B, C, D, w, tau):
    R = np.linalg.solve(1j * w[:, None, None] * np.eye(A.shape[0]) - A,
                        np.broadcast_to(B, (w.size,) + B.shape))
    return (C @ R + D) * np.exp(-1j * w[:, None, None] * np.asarray(tau))


def test_hold_factor_is_one_pulse_over_its_sample_sum():
    dt = 0.02
    w = np.array([1e-10, 0.3, 10.0, 60.0, 150.0])
    for hold, (a, b) in {"zoh": (0.0, dt), "zoh-mid": (-dt / 2, dt / 2)}.items():
        ref = (np.exp(-1j * w * a) - np.exp(-1j * w * b)) / (1j * w) / dt
        np.testing.assert_allclose(hold_factor(w, dt, hold), ref, rtol=1e-9)
    with pytest.raises(InputError):
        hold_factor(w, dt, "foh")


@pytest.mark.parametrize("hold", ["zoh", "zoh-mid"])
def test_two_input_system_with_delays_matches_the_record_exactly(hold):
    """Two inputs, feed-through in both, a fractional delay and one of exactly 2.5 / 2 samples
    (zoh / zoh-mid: a change on a sample instant), omega dt up to 1.2."""
    A = np.array([[-2.0, 5.0, 0.0], [-5.0, -2.0, 1.0], [0.0, 0.0, -8.0]])
    B = np.array([[1.0, 0.3], [0.5, 0.0], [0.0, 2.0]])
    C = np.array([[1.0, 0.0, 0.4], [0.0, 1.0, 1.0]])
    D = np.array([[0.0, 0.0], [0.7, -0.2]])
    dt, tau = 0.02, np.array([0.013, 0.05])
    w = np.linspace(0.5, 1.2 / dt, 30)
    meas = measured_response(A, B, C, D, dt, tau, hold, w)
    got = held_response(A, B, C, D, dt, w, tau, hold).H[0]
    scale = np.abs(meas).max(axis=0)
    assert np.max(np.abs(got - meas) / scale) < 1e-9
    # the continuous response is not what the samples see (aliasing, the feed-through's timing)
    assert np.max(np.abs(continuous(A, B, C, D, w, tau) - meas) / scale) > 1e-2


@pytest.mark.parametrize("hold", ["zoh", "zoh-mid"])
def test_model_response_with_sample_time_is_the_records(hold):
    """C2 with an input delay and a_z's feed-through: ``frequency_response(sample_time=dt)``
    equals the record's rectangle-rule transform over the held input's exact one to ~1e-9
    (measured 1e-12) at omega dt up to 1.2; the continuous response is 0.4-1.3 % off there."""
    tau, dt = 0.033, 0.02
    model = aeframe.get_model("rigid", "c2", delays=True, values={"delay_delta": tau})
    ss = model.statespace()
    A, B, C, D = (np.asarray(getattr(ss, m), dtype=float) for m in "ABCD")
    w = np.linspace(0.5, 1.2 / dt, 25)
    meas = measured_response(A, B, C, D, dt, [tau], hold, w)
    got = model.frequency_response(w, sample_time=dt, input_hold=hold)
    scale = np.abs(meas).max(axis=0)
    assert np.max(np.abs(got - meas) / scale) < 1e-9
    assert np.max(np.abs(model.frequency_response(w) - meas) / scale) > 2e-3
    # batched parameter sets: each set's response
    th = np.stack([model.theta0, model.theta0 * 1.1])
    Hb = model.frequency_response(w, th, sample_time=dt, input_hold=hold)
    np.testing.assert_allclose(Hb[0], got, rtol=1e-12)
    np.testing.assert_allclose(Hb[1], model.frequency_response(w, th[1], sample_time=dt,
                                                               input_hold=hold), rtol=1e-12)


@pytest.mark.parametrize("hold", ["zoh", "zoh-mid"])
@pytest.mark.parametrize("name, free", [
    ("rigid", None),                                              # affine
    ("full", ["Cz_alpha", "Cm_q", "omega_1", "delay_delta"]),     # non-affine, delay free
])
def test_sampled_sensitivities_match_finite_differences(hold, name, free):
    model = aeframe.get_model(name, "c2", delays=True, values={"delay_delta": 0.027})
    if free is not None:
        model = model.free(free)
    else:
        model = model.free(["delay_delta"])
    w = np.linspace(0.5, 50.0, 20)
    th = model.theta0
    opts = {"sample_time": 0.02, "input_hold": hold}
    H, dH = model.sensitivities(w, th, **opts)
    np.testing.assert_allclose(H, model.frequency_response(w, th, **opts), rtol=1e-10,
                               atol=1e-13 * np.abs(H).max())
    Hb, dHb = model.sensitivities(w, np.stack([th, th]), **opts)
    np.testing.assert_allclose(dHb[1], dH, rtol=1e-12, atol=1e-15)
    for k in range(th.size):
        h = 1e-6 * max(abs(th[k]), 1.0)
        e = np.zeros_like(th)
        e[k] = h
        fdiff = (model.frequency_response(w, th + e, **opts)
                 - model.frequency_response(w, th - e, **opts)) / (2 * h)
        np.testing.assert_allclose(dH[..., k], fdiff, rtol=1e-5, atol=1e-8 * np.abs(H).max(),
                                   err_msg=model.free_names[k])


def test_unknown_hold_is_a_named_error():
    model = aeframe.get_model("rigid", "c2")
    with pytest.raises(InputError, match="hold"):
        model.frequency_response([1.0, 2.0], sample_time=0.02, input_hold="linear")


@pytest.mark.parametrize("kind", ["schroeder", pytest.param("oms", marks=pytest.mark.slow)])
def test_fdmle_is_unbiased_on_a_noise_free_multisine_from_trim(kind):
    """C2, a 30-s multisine from trim at 50 Hz (the design module's default Schroeder sweep, or
    a phase-optimized multisine: its phase optimization takes ~30 s on a loaded machine, hence
    slow), noise-free, fitted by fd-mle with the planned sensor noise as known noise (the design
    module's setup; the transient term estimated on the record's bins): every derivative within
    0.1 of its std (measured < 1e-6 std, the residual's non-centrality 2e-19; with the
    continuous model and the feed-through's sinc, before: Cm_q / Cm_delta 0.09 / 0.15 std
    (Schroeder), 0.15 / 0.19 std (OMS), non-centrality 0.14)."""
    noise = {"alpha": 1e-3, "q": 1e-3, "a_z": 5e-3}
    lo, hi = design.default_band(aeframe.load_aircraft("c2"), 30.0, 50.0)
    # (a short phase optimization: the bias does not depend on the peak factor's last per cent)
    oms = {"kind": "oms", "omega_min": lo, "omega_max": hi, "duration": 30.0,
           "amplitude": np.deg2rad(2.0), "restarts": 1, "iterations": 10}
    exp = design.Experiment("c2", duration=30, sample_rate=50, noise_std=noise,
                            **({"input": oms} if kind == "oms" else {}))
    data = aeframe.get_datasource("simulated-time", aircraft="c2", model="full",
                                  input=exp.input_samples(), sample_rate=50.0).load()
    data = dataclasses.replace(data, noise_std=np.array([noise[c] for c in data.output_names]))
    model = aeframe.get_model("full", "c2")
    truth = dict(data.metadata["true_values"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = aeframe.get_estimator("fd-mle", noise="known", covariance="white").fit(model, data)
    assert res.info["transient"] == "estimated"
    off = {p: abs(res.estimates[p] - truth[p]) / res.std[p] for p in res.parameter_names}
    assert max(off.values()) < 0.1, off


def test_fdmle_is_unbiased_beyond_the_default_band_cap():
    """C2 at 25 Hz, a multisine to 30 rad/s, noise-free, fitted with the band given up to
    omega dt = 1.2 (the default cap is 0.25): the exact sampled response leaves no bias (measured
    1e-10 std); the continuous response is 1.8 std off on the same data."""
    noise = {"alpha": 1e-3, "q": 1e-3, "a_z": 5e-3}
    inp = [{"kind": "multisine", "amplitude": 0.02, "omega_min": 0.3, "omega_max": 30.0,
            "duration": 30.0, "rest": 0.0}]
    rec = aeframe.get_datasource("simulated-time", aircraft="c2", model="full", sample_rate=25.0,
                                 input=inp).load()
    rec = dataclasses.replace(rec, noise_std=np.array([noise[c] for c in rec.output_names]))
    truth = rec.metadata["true_values"]
    fd = rec.to_frequency_data(band=(0.3, 30.0))
    assert fd.omega.max() / 25.0 > 1.15
    plain = dataclasses.replace(fd, metadata={k: v for k, v in fd.metadata.items()
                                              if k != "input_hold"})
    off = []
    for d in (fd, plain):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = aeframe.get_estimator("fd-mle", noise="known").fit(aeframe.get_model("full", "c2"),
                                                                   d)
        off.append(max(abs(r.estimates[p] - truth[p]) / r.std[p] for p in r.parameter_names))
    assert off[0] < 0.01 and off[1] > 0.5, off


def test_measured_inputs_see_the_continuous_response_held_ones_the_sampled():
    """C2 longitudinal with V and theta measured, 50 Hz, ``"zoh"``: a record from an
    independent event simulation (the elevator held; V, theta smooth outputs of a third-order
    filter of a second held sequence, simulated with the aircraft) transformed by
    ``time_to_frequency(measured=["V", "theta"])``. With the response the data's metadata asks
    for (``sampled_response_options``: held column sampled, measured columns continuous) the
    model matches the empirical ``Z/U_delta`` to the cubic rule's accuracy (measured 6.5e-7 of
    each output's peak, a_z; 2e-8 the others); with the held response in every column (the old
    behaviour) a_z is off by 5.3e-3 of its peak (the V column's feed-through D e^{j w dt/2}/sinc
    instead of D: 12.5 % at omega dt = 0.25), with the continuous one everywhere 8.3e-3 (and
    7.7e-2 in q_dot). The elevator column matches a record of the elevator alone to 1e-11."""
    from aeframe.core.data import TimeSeriesData
    from aeframe.core.sampling import sampled_response_options
    from aeframe.signals.fourier import bin_frequencies, time_to_frequency

    dt, hold, N = 0.02, "zoh", 3200
    model = aeframe.get_model("rigid", "c2", rigid_body="longitudinal",
                              measured_inputs=["V", "theta"])
    assert model.input_names == ["delta", "V", "theta"]
    ss = model.statespace()
    A, B, C, D = (np.asarray(getattr(ss, m), dtype=float) for m in "ABCD")
    n = A.shape[0]
    # the measured variables: a triple pole at -4 rad/s driven by a held sequence; V and theta
    # two of its states (smooth: their third derivative is the first to jump)
    Ae = np.array([[-4.0, 1.0, 0.0], [0.0, -4.0, 1.0], [0.0, 0.0, -4.0]])
    Be = np.array([[0.0], [0.0], [64.0]])
    cV, cth = np.array([3.0, 0.0, 0.0]), np.array([0.0, 0.02, 0.0])
    Aa = np.block([[A, B[:, 1:2] * cV + B[:, 2:3] * cth], [np.zeros((3, n)), Ae]])
    Ba = np.block([[B[:, :1], np.zeros((n, 1))], [np.zeros((3, 1)), Be]])
    Ca = np.block([[C, D[:, 1:2] * cV + D[:, 2:3] * cth], [np.zeros((2, n)), np.stack([cV, cth])]])
    Da = np.vstack([np.column_stack([D[:, 0], np.zeros(C.shape[0])]), np.zeros((2, 2))])
    rng = np.random.default_rng(11)
    u = np.zeros((N, 2))
    u[10:1100, 0] = 0.02 * rng.standard_normal(1090)
    u[10:1100, 1] = rng.standard_normal(1090)
    y = event_record(Aa, Ba, Ca, Da, u, dt, [0.0, 0.0], hold)
    p = C.shape[0]
    rec = TimeSeriesData(np.arange(N) * dt, np.column_stack([u[:, 0], y[:, p:]]), y[:, :p],
                         ["delta", "V", "theta"], list(model.output_names),
                         metadata={"input_hold": hold})
    w = bin_frequencies(N * dt, (0.5, 0.25 / dt))
    frd = time_to_frequency(rec, w, measured=["V", "theta"], hold=hold)
    assert frd.metadata["measured_inputs"] == ["V", "theta"]
    opts = sampled_response_options(model, frd)
    assert opts == {"sample_time": dt, "input_hold": hold, "measured_inputs": ["V", "theta"]}
    r = np.asarray(frd.metadata["input_ratios"])                   # U_V/U_delta, U_theta/U_delta
    assert frd.metadata["ratio_inputs"] == ["V", "theta"]

    def seen(H):
        return H[:, :, 0] + H[:, :, 1] * r[:, :1] + H[:, :, 2] * r[:, 1:]

    w = frd.omega
    z = frd.response[:, :, 0]
    live = np.abs(z).max(axis=0) > 0                        # (C2's a_x sees none of these)
    z, scale = z[:, live], np.abs(z[:, live]).max(axis=0)
    iz = [o for o, keep in zip(model.output_names, live, strict=True) if keep].index("a_z")
    got = model.frequency_response(w, **opts)[:, live]
    err = np.abs(seen(got) - z) / scale
    assert np.max(err) < 1e-5
    # the old behaviour (every column held) and the continuous response: visibly off
    old = model.frequency_response(w, sample_time=dt, input_hold=hold, measured_inputs=[])
    old = old[:, live]
    assert np.max(np.abs(seen(old) - z)[:, iz] / scale[iz]) > 100 * np.max(err[:, iz])
    Hc = model.frequency_response(w)[:, live]
    np.testing.assert_allclose(got[:, :, 1:], Hc[:, :, 1:], rtol=1e-13, atol=0)
    ia = model.output_names.index("a_z")
    cap = model.frequency_response([0.25 / dt], sample_time=dt, input_hold=hold,
                                   measured_inputs=[])[0, ia, 1]
    assert abs(cap / model.frequency_response([0.25 / dt])[0, ia, 1] - 1) > 0.12
    # the held column against a record of the elevator alone (the aircraft's own inputs)
    meas = measured_response(A, B[:, :1], C, D[:, :1], dt, [0.0], hold, w, N=N)[:, live]
    assert np.max(np.abs(got[:, :, :1] - meas) / np.abs(meas).max(axis=0)) < 1e-9
    # sensitivities: the same columns
    Hs, dHs = model.sensitivities(w, **opts)
    np.testing.assert_allclose(Hs[:, live], got, rtol=1e-13, atol=0)
    _, dHc = model.sensitivities(w)
    np.testing.assert_allclose(dHs[..., 1:, :], dHc[..., 1:, :], rtol=1e-13, atol=0)
    _, dHh = model.sensitivities(w, sample_time=dt, input_hold=hold, measured_inputs=[])
    np.testing.assert_allclose(dHs[..., :1, :], dHh[..., :1, :], rtol=1e-12, atol=0)


@pytest.mark.parametrize("hold", ["zoh", "zoh-mid"])
def test_static_gain_is_its_feed_through_delayed_over_the_hold(hold):
    """No states (a pure gain, where LAPACK's balancing refuses a 0 x 0 matrix): the response
    is exactly ``D z^{-k-[f>0]}/eta`` for the total delay ``(k + f) dt`` (transport delay plus
    the hold's offset): the feed-through samples the held input at ``n - k - [f > 0]``."""
    dt, w = 0.02, np.array([0.5, 7.0, 40.0, np.pi / 0.02])
    D = np.array([[2.0, -0.5], [0.25, 3.0]])
    tau = np.array([0.0, 0.031])                   # 0 and 1.55 samples
    r = held_response(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), D, dt, w, tau, hold,
                      dD=np.ones((1, 2, 2)), delay_sensitivity=True)
    total = tau / dt + OFFSET[hold]                # in samples
    k = np.floor(total + 1e-12)
    shift = k + (total - k > 1e-12)
    wd = w * dt
    eta = (np.sinc(wd / (2 * np.pi)) * (np.exp(-0.5j * wd) if hold == "zoh" else 1.0))
    want = D[None] * np.exp(-1j * wd[:, None, None] * shift[None, None, :]) / eta[:, None, None]
    np.testing.assert_allclose(r.H[0], want, rtol=1e-14, atol=0)
    assert r.dH is not None and r.dH_ddelay is not None
    np.testing.assert_allclose(r.dH[0, ..., 0], want / D[None], rtol=1e-14, atol=0)
    assert not np.any(r.dH_ddelay)                # piecewise constant in the delay


def test_sampled_response_refuses_frequencies_above_nyquist():
    """At omega = 2 pi/dt the hold factor is 0 (C2 returned ~3e16): a named InputError for
    every frequency above pi/dt; the Nyquist bin itself (a record's own) is finite and kept."""
    dt = 0.02
    model = aeframe.get_model("rigid", "c2")
    for w in ([2 * np.pi / dt], [1.0, 1.01 * np.pi / dt]):
        with pytest.raises(InputError) as e:
            model.frequency_response(w, sample_time=dt, input_hold="zoh")
        assert e.value.field == "omega"
        with pytest.raises(InputError):
            model.sensitivities(w, sample_time=dt)
        with pytest.raises(InputError):
            held_response(*(np.asarray(getattr(model.statespace(), m), dtype=float)
                            for m in "ABCD"), dt, np.asarray(w))
    H = model.frequency_response([np.pi / dt], sample_time=dt, input_hold="zoh")
    assert np.all(np.isfinite(H)) and np.abs(H).max() < 1e3
    # the continuous response has no Nyquist
    assert np.all(np.isfinite(model.frequency_response([2 * np.pi / dt])))


def test_measured_inputs_names_model_inputs():
    """``measured_inputs=`` naming no input of the model is a named error, not a silent no-op."""
    model = aeframe.get_model("rigid", "c2", rigid_body="longitudinal", measured_inputs=["V"])
    with pytest.raises(InputError) as e:
        model.frequency_response([1.0], sample_time=0.02, measured_inputs=["airspeed"])
    assert e.value.field == "measured_inputs"
