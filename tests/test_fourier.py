"""Finite Fourier transforms, chirp z vs direct evaluation, and fd-mle on Fourier-transformed
time data. References are closed-form integrals and independent evaluations."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import aeframe
from aeframe import signals
from aeframe.core.data import TimeSeriesData
from aeframe.core.errors import DataError, InputError
from aeframe.signals import fourier


def _exp_integral(a: np.ndarray, T: float) -> np.ndarray:
    """int_0^T exp(j a t) dt."""
    a = np.asarray(a, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.expm1(1j * a * T) / (1j * a)
    return np.where(np.abs(a) < 1e-12, T, out)


def sinusoid_transform(w0: float, phase: float, omega: np.ndarray, T: float) -> np.ndarray:
    """Analytic int_0^T sin(w0 t + phase) exp(-j omega t) dt."""
    return (np.exp(1j * phase) * _exp_integral(w0 - omega, T)
            - np.exp(-1j * phase) * _exp_integral(-w0 - omega, T)) / 2j


def test_sinusoid_against_analytic_value():
    dt, n = 0.01, 1501                      # T = 15 s, not a multiple of the period
    t = np.arange(n) * dt
    w0, ph = 2.7, 0.4
    x = np.sin(w0 * t + ph)
    omega = np.array([0.31, 1.0, 2.7, 2.71, 5.55, 12.0, 40.0])   # off-bin, arbitrary
    ref = sinusoid_transform(w0, ph, omega, t[-1])
    X = fourier.fourier_transform(x, dt, omega, quadrature="cubic", method="direct")
    assert np.max(np.abs(X - ref) / np.max(np.abs(ref))) < 5e-8      # O((w dt)^4)
    # the plain sum (rectangle rule) is far less accurate: the end correction matters
    R = fourier.fourier_transform(x, dt, omega, quadrature="rectangle")
    assert np.max(np.abs(R - ref) / np.max(np.abs(ref))) > 1e-4


def test_cubic_rule_is_fourth_order():
    w0, omega = 3.0, np.array([0.7, 4.0, 9.0])
    errs = []
    for dt in (0.04, 0.02):
        n = int(round(6.0 / dt)) + 1
        t = np.arange(n) * dt
        ref = sinusoid_transform(w0, 0.0, omega, t[-1])
        errs.append(np.max(np.abs(fourier.fourier_transform(np.sin(w0 * t), dt, omega) - ref)))
    assert errs[0] / errs[1] > 12        # 2^4 = 16 for an O(dt^4) rule


def test_held_signals_exact():
    rng = np.random.default_rng(3)
    dt, n = 0.05, 40
    u = rng.standard_normal(n)
    omega = np.array([0.2, 1.3, 7.0, 25.0])
    # zoh: u_n on [n dt, (n+1) dt)
    ref = sum(u[k] * (np.exp(-1j * omega * (k + 1) * dt) - np.exp(-1j * omega * k * dt))
              / (-1j * omega) for k in range(n))
    X = fourier.fourier_transform(u, dt, omega, quadrature="zoh", method="direct")
    np.testing.assert_allclose(X, ref, rtol=1e-12, atol=1e-14)
    # zoh-mid: u_n on [(n - 1/2) dt, (n + 1/2) dt)
    ref = sum(u[k] * (np.exp(-1j * omega * (k + 0.5) * dt) - np.exp(-1j * omega * (k - 0.5) * dt))
              / (-1j * omega) for k in range(n))
    X = fourier.fourier_transform(u, dt, omega, quadrature="zoh-mid", method="direct")
    np.testing.assert_allclose(X, ref, rtol=1e-12, atol=1e-14)


def test_direct_sum_matches_naive_sum_at_arbitrary_frequencies():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((1003, 2))
    dt = 0.013
    omega = np.sort(rng.uniform(0.01, 200.0, 37))
    naive = np.exp(-1j * np.outer(omega, np.arange(1003) * dt)) @ x
    S = fourier.dft_sum(x, dt, omega, method="direct")
    np.testing.assert_allclose(S, naive, rtol=1e-11, atol=1e-11 * np.max(np.abs(naive)))


def test_chirp_z_agrees_with_direct():
    rng = np.random.default_rng(2)
    x = rng.standard_normal(6000)
    dt = 0.01
    omega = np.linspace(0.5, 40.0, 300)
    a = fourier.fourier_transform(x, dt, omega, "cubic", method="direct")
    b = fourier.fourier_transform(x, dt, omega, "cubic", method="czt")
    assert np.max(np.abs(a - b)) < 1e-9 * np.max(np.abs(a))
    with pytest.raises(InputError, match="uniformly spaced"):
        fourier.dft_sum(x, dt, np.geomspace(0.5, 40.0, 50), method="czt")
    with pytest.raises(InputError, match="quadrature"):
        fourier.fourier_transform(x, dt, omega, quadrature="simpson")


def _periodic_record(aircraft, model_name: str, fs: float, band=(0.3, 20.0), noise=None,
                     seed=0) -> TimeSeriesData:
    return aeframe.get_datasource(
        "simulated-time", aircraft=aircraft, model=model_name, sample_rate=fs,
        input={"kind": "multisine", "omega_min": band[0], "omega_max": band[1], "duration": 40.0,
               "amplitude": 0.02},
        initial_state="periodic", noise_std=noise, seed=seed).load()


def test_fd_mle_on_noise_free_fourier_transform_recovers_truth(tiny):
    data = _periodic_record(tiny, "full", 200.0)
    truth = aeframe.get_model("full", tiny).theta0
    start = aeframe.get_model("full", tiny, values=dict(zip(aeframe.RIGID_DERIVATIVES,
                                                            truth * 1.15, strict=True)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", aeframe.EstimationWarning)
        res = aeframe.get_estimator("fd-mle").fit(start, data)
    assert res.converged
    np.testing.assert_allclose(res.theta, truth, rtol=1e-4)


def test_transform_points_and_weights_give_output_error(tiny):
    """The empirical transfer function with |U|-scaled noise levels: its weighted residual
    equals the output-error residual Z - H U at every point, for any H."""
    data = _periodic_record(tiny, "rigid", 100.0, noise={"alpha": 1e-4, "q": 2e-4, "a_z": 2e-3},
                            seed=5)
    fd = data.to_frequency_data()
    U = fd.metadata["input_transform"]
    Z = fourier.fourier_transform(data.outputs, data.dt, fd.omega, "rectangle")
    H = np.random.default_rng(0).standard_normal(fd.response.shape[:2]) * (1 + 1j)
    lhs = np.abs(fd.response[:, :, 0] - H) / fd.noise_std[:, :, 0]
    sigma_v = np.asarray(data.noise_std) * data.dt * np.sqrt(data.n_samples)
    rhs = np.abs(Z - H * U[:, None]) / sigma_v
    np.testing.assert_allclose(lhs, rhs, rtol=1e-10)
    assert fd.metadata["noise_profile"] and not fd.metadata["noise_std_relative"]
    # bins of the record: uniformly spaced by 2 pi / T
    np.testing.assert_allclose(np.diff(fd.omega), 2 * np.pi / (data.n_samples * data.dt))


def test_fd_mle_crb_matches_sample_spread_on_noisy_records(tiny):
    """Monte-Carlo check of the output-error weighting: fd-mle's Cramér-Rao bound on Fourier
    data vs the spread of its estimates over seeded records (cheap rigid model)."""
    ests, crbs = [], []
    model = aeframe.get_model("rigid", tiny)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", aeframe.EstimationWarning)
        for seed in range(12):
            data = _periodic_record(tiny, "rigid", 50.0, band=(0.3, 12.0),
                                    noise={"alpha": 2e-3, "q": 4e-3, "a_z": 5e-2}, seed=seed)
            r = aeframe.get_estimator("fd-mle", noise="known").fit(model, data)
            ests.append(r.theta)
            crbs.append(np.sqrt(np.diag(r.covariance)))
    spread = np.std(ests, axis=0, ddof=1)
    ratio = spread / np.mean(crbs, axis=0)
    # 12 runs: the sample std of a normal is within ~[0.55, 1.45] of the truth at >99 %
    assert np.all((ratio > 0.5) & (ratio < 1.6)), ratio


def test_constant_offsets_vanish_at_record_bins():
    rng = np.random.default_rng(4)
    dt, n = 0.02, 777
    x = rng.standard_normal(n)
    for quad in ("rectangle", "cubic"):
        T = fourier.record_length(n, dt, quad)
        w = fourier.bin_frequencies(T, (0.1, 20.0))
        a = fourier.fourier_transform(x, dt, w, quad)
        b = fourier.fourier_transform(x + 3.7, dt, w, quad)
        assert np.max(np.abs(a - b)) < 1e-10 * np.max(np.abs(a))


def test_h1_estimate_and_coherence(tiny):
    rng = np.random.default_rng(7)
    u = 0.01 * rng.standard_normal(20000)       # broadband input, 200 s at 100 Hz
    model = aeframe.get_model("rigid", tiny)
    ss = model.statespace()
    sim = signals.simulate_flight(ss.A, ss.B, ss.C, ss.D, u, 0.01)
    data = TimeSeriesData(np.arange(u.size) * 0.01, u, sim["y"], ["delta"], ss.output_names,
                          metadata={"input_hold": "zoh-mid"})
    est = data.frequency_response_estimate(nperseg=2048, band=(1.0, 15.0))
    H = model.frequency_response(est.omega)
    coh = est.metadata["coherence"]
    # noise-free: coherence ~ 1 but for the leakage of the windowed segments
    assert np.median(coh[:, :2]) > 0.99 and np.min(coh[:, :2]) > 0.9
    err = np.abs(est.response - H) / np.abs(H)
    assert np.median(err[:, :2]) < 0.02
    assert est.noise_std.shape == est.response.shape


def test_bad_requests_are_named_errors(tiny):
    data = _periodic_record(tiny, "rigid", 50.0)
    with pytest.raises(DataError, match="omega"):
        data.to_frequency_data(np.array([0.0, 1.0, 2.0]))
    two = TimeSeriesData(data.t, np.c_[data.inputs, data.inputs], data.outputs,
                         ["delta", "delta2"], data.output_names)
    # several commanded inputs are transformed (issue 21): each frequency is referred to the
    # strongest input and every input is kept as a ratio U_k/U_r; two identical inputs have
    # ratio exactly 1 everywhere, and it is the estimators' separability check that says they
    # cannot be told apart
    f = two.to_frequency_data()
    assert f.metadata["ratio_inputs"] == ["delta", "delta2"]
    np.testing.assert_allclose(np.asarray(f.metadata["input_ratios"]), 1.0, rtol=1e-12)
    with pytest.raises(InputError, match="hold"):
        data.to_frequency_data(hold="foh")
    with pytest.raises(DataError, match="frequency point"):
        data.to_frequency_data(band=(1.0, 1.01))


def test_feedthrough_of_a_held_input_carries_the_hold_factor():
    """A record with mid-interval held inputs, simulated independently (scipy's exact zoh
    discretization on half steps, the command changing halfway between samples): its transforms
    give D / sinc(w dt / 2) for the feed-through, so an accelerometer's response differs from
    H(jw) by (w dt)^2/24; ``sample_time`` gives the response the samples see, exactly (the
    sampled-data transfer function over the hold's factor; the record starts at rest and ends
    there, so no transient)."""
    from scipy.signal import cont2discrete, dlsim, lfilter

    model = aeframe.get_model("rigid", "c2")
    ss = model.statespace()
    dt, n = 0.02, 16000
    rng = np.random.default_rng(1)
    u = np.zeros(n)
    u[100:5800] = lfilter([0.3], [1, -0.7], 0.01 * rng.standard_normal(5700))
    Ad, Bd, *_ = cont2discrete((ss.A, ss.B, ss.C, ss.D), dt / 2, method="zoh")
    uh = np.empty(2 * n)
    uh[0::2] = u                       # [t_n, t_n + dt/2): u_n
    uh[1::2] = np.r_[u[1:], 0.0]       # [t_n + dt/2, t_n+1): u_n+1
    _, _, xh = dlsim((Ad, Bd, np.eye(ss.A.shape[0]), np.zeros_like(Bd), dt / 2), uh)
    y = xh[0::2] @ ss.C.T + u[:, None] @ ss.D.T
    data = TimeSeriesData(np.arange(n) * dt, u, y, ["delta"], ss.output_names,
                          metadata={"input_hold": "zoh-mid"})
    f = data.to_frequency_data(np.linspace(5.0, 60.0, 12), band=(5.0, 60.0))
    j = ss.output_names.index("a_z")
    Z = f.response[:, j, 0]
    H = model.frequency_response(f.omega)[:, j, 0]
    Hs = model.frequency_response(f.omega, sample_time=dt)[:, j, 0]
    err, err_s = np.abs(Z - H) / np.abs(H), np.abs(Z - Hs) / np.abs(H)
    assert err[-1] > 0.05                     # (1.2)^2/24 = 6 % at 60 rad/s, 50 Hz
    assert np.all(err_s < 1e-9), err_s        # measured 1e-13
    # the same for every output (the continuous response's aliasing is 4-7 % on alpha and q at
    # 60 rad/s), relative to each output's peak (the record's rounding is ~1e-10 absolute)
    Zall = f.response[:, :, 0]
    Hall = model.frequency_response(f.omega, sample_time=dt)[:, :, 0]
    assert np.max(np.abs(Zall - Hall) / np.abs(Hall).max(axis=0)) < 1e-9
