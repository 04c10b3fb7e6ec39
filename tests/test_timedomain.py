"""Input design, exact sampled-data simulation, Dryden turbulence, sensor noise and the
simulated-time data source. References: scipy.signal (cont2discrete, dlsim), closed forms and
seeded Monte-Carlo statistics."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal as sps

import aeframe
from aeframe import signals
from aeframe.core.errors import DataError, InputError
from aeframe.lti.discrete import zoh
from conftest import load_example


def _random_system(rng, n=4, m=1, p=2):
    A = rng.standard_normal((n, n))
    A -= (np.max(np.real(np.linalg.eigvals(A))) + 0.5) * np.eye(n)     # stable
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), rng.standard_normal((p, m))


def test_zoh_discretization_matches_cont2discrete():
    rng = np.random.default_rng(0)
    A, B, C, D = _random_system(rng, 5, 2)
    for dt in (0.001, 0.05, 0.7):
        Phi, Gam = zoh(A, B, dt)
        Ad, Bd, *_ = sps.cont2discrete((A, B, C, D), dt, method="zoh")
        np.testing.assert_allclose(Phi, Ad, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(Gam, Bd, rtol=1e-12, atol=1e-13)
    # batched
    As = np.stack([A, 0.5 * A])
    Phi, Gam = zoh(As, np.stack([B, B]), 0.1)
    Ad, Bd, *_ = sps.cont2discrete((0.5 * A, B, C, D), 0.1, method="zoh")
    np.testing.assert_allclose(Phi[1], Ad, rtol=1e-12, atol=1e-13)


def test_simulation_matches_dlsim_for_both_holds():
    rng = np.random.default_rng(1)
    A, B, C, D = _random_system(rng)
    dt, u = 0.02, rng.standard_normal(300)
    sim = signals.simulate_flight(A, B, C, D, u, dt, hold="zoh")
    Ad, Bd, Cd, Dd, _ = sps.cont2discrete((A, B, C, D), dt, method="zoh")
    _, y_ref, x_ref = sps.dlsim((Ad, Bd, Cd, Dd, dt), u)
    np.testing.assert_allclose(sim["y"], y_ref, rtol=1e-10, atol=1e-12)
    # mid-interval hold = a half-step zoh fed u_n on [t_n, t_n + dt/2) and u_{n+1} after it
    sim = signals.simulate_flight(A, B, C, D, u, dt, hold="zoh-mid")
    Ah, Bh, Ch, Dh, _ = sps.cont2discrete((A, B, C, D), dt / 2, method="zoh")
    v = np.empty(2 * u.size)
    v[0::2], v[1::2] = u, np.r_[u[1:], u[-1]]
    _, _, xh = sps.dlsim((Ah, Bh, Ch, Dh, dt / 2), v)
    np.testing.assert_allclose(sim["x"], xh[0::2], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(sim["y"], xh[0::2] @ C.T + u[:, None] @ D.T, rtol=1e-10, atol=1e-12)


def test_periodic_initial_state_removes_transients():
    rng = np.random.default_rng(2)
    A, B, C, D = _random_system(rng)
    u = signals.multisine(0.01, 0.5, 20.0, 10.0)
    once = signals.simulate_flight(A, B, C, D, u, 0.01, x0="periodic")
    twice = signals.simulate_flight(A, B, C, D, np.r_[u, u], 0.01, x0="periodic")
    np.testing.assert_allclose(twice["x"][u.size:], once["x"], atol=1e-12)
    np.testing.assert_allclose(twice["x"][u.size:], twice["x"][:u.size], atol=1e-12)


def test_input_designs():
    dt = 0.01
    u = signals.three_two_one_one(dt, amplitude=0.1, unit_time=0.3)
    m = 30
    assert u.size == 7 * m
    np.testing.assert_array_equal(u, 0.1 * np.r_[np.ones(3 * m), -np.ones(2 * m), np.ones(m),
                                                 -np.ones(m)])
    d = signals.doublet(dt, 2.0, 0.5)
    np.testing.assert_array_equal(d, np.r_[2 * np.ones(50), -2 * np.ones(50)])
    # multisine: harmonics of 1/T only, inside the band, equal power, Schroeder phases, peak-scaled
    T, lo, hi = 20.0, 1.0, 10.0
    ms = signals.multisine(dt, lo, hi, T, amplitude=0.05)
    assert np.isclose(np.max(np.abs(ms)), 0.05)
    spec = np.abs(np.fft.rfft(ms))
    w = 2 * np.pi * np.fft.rfftfreq(ms.size, dt)
    lines = spec > 1e-8 * spec.max()
    np.testing.assert_allclose(w[lines], signals.multisine_frequencies(lo, hi, T), rtol=1e-12)
    np.testing.assert_allclose(spec[lines], spec[lines][0], rtol=1e-9)
    k = np.arange(1, lines.sum() + 1)
    phases = np.angle(np.fft.rfft(ms)[lines]) - np.angle(np.fft.rfft(ms)[lines][0])
    expected = -np.pi * k * (k - 1) / k.size
    np.testing.assert_allclose(np.exp(1j * phases), np.exp(1j * (expected - expected[0])), atol=1e-9)
    # Schroeder phasing keeps the crest factor far below that of zero phases
    zero_phase = np.cos(np.outer(np.arange(ms.size) * dt, signals.multisine_frequencies(lo, hi, T))).sum(1)
    crest = lambda x: np.max(np.abs(x)) / np.sqrt(np.mean(x**2))  # noqa: E731
    assert crest(ms) < 0.5 * crest(zero_phase)


@pytest.mark.parametrize("design", [signals.linear_sweep, signals.log_sweep])
def test_sweeps_put_their_energy_in_the_band(design):
    dt, lo, hi = 0.01, 2.0, 20.0
    u = design(dt, lo, hi, 30.0)
    spec = np.abs(np.fft.rfft(u)) ** 2
    w = 2 * np.pi * np.fft.rfftfreq(u.size, dt)
    inside = spec[(w >= 0.9 * lo) & (w <= 1.1 * hi)].sum() / spec.sum()
    assert inside > 0.95
    # instantaneous frequency from the phase of the analytic signal vs the design law
    from scipy.signal import hilbert
    t = np.arange(u.size) * dt
    f = np.gradient(np.unwrap(np.angle(hilbert(u)))) / dt
    law = (lo + (hi - lo) * t / 30.0 if design is signals.linear_sweep
           else lo * (hi / lo) ** (t / 30.0))
    mid = (t > 2.0) & (t < 28.0)
    assert np.median(np.abs(f[mid] / law[mid] - 1)) < 0.05


def test_design_input_sequence_and_errors():
    u, parts = signals.design_input([{"kind": "3211", "unit_time": 0.2, "delay": 0.5, "rest": 1.0},
                                     {"kind": "multisine", "duration": 5.0, "rest": 0.5}], 0.01)
    assert parts[0]["start"] == 50 and parts[0]["stop"] == 50 + 140
    assert parts[1]["start"] == 50 + 140 + 100 and parts[1]["period"] == 500
    assert u.size == 50 + 140 + 100 + 500 + 50
    with pytest.raises(InputError, match="unknown input design"):
        signals.design_input("chirp", 0.01)
    with pytest.raises(InputError, match="bad parameters"):
        signals.design_input({"kind": "doublet", "width": 1.0}, 0.01)
    with pytest.raises(InputError, match="omega_min"):
        signals.multisine(0.01, 5.0, 1.0, 10.0)


@pytest.mark.slow
def test_dryden_psd_against_theory():
    """Seeded statistics: Welch PSD of the exactly discretized shaping filter vs the MIL form."""
    sigma, L, V, dt = 1.5, 300.0, 100.0, 0.02
    rng = np.random.default_rng(11)
    w_g = signals.dryden_vertical(150_000, dt, sigma, L, V, rng)
    assert abs(np.std(w_g) / sigma - 1) < 0.05
    f, P = sps.welch(w_g, fs=1 / dt, nperseg=4096)
    w = 2 * np.pi * f
    est = P / (2 * np.pi)                     # one-sided per Hz -> one-sided per rad/s
    theory = signals.dryden_psd(w, sigma, L, V)
    band = (w > 0.05) & (w < 10.0)
    # the average over many bins is well determined (each Welch bin has ~100 averages)
    ratio = est[band] / theory[band]
    assert abs(np.mean(ratio) - 1) < 0.05
    assert np.all(np.abs(ratio - 1) < 0.5)
    # normalization: the theoretical PSD integrates to sigma^2
    ww = np.linspace(0, 2000, 400_001)
    assert abs(np.trapezoid(signals.dryden_psd(ww, sigma, L, V), ww) / sigma**2 - 1) < 2e-3


def test_sensor_noise_by_std_and_snr():
    rng = np.random.default_rng(5)
    y = np.c_[np.sin(np.linspace(0, 60, 50_000)), 3 * np.cos(np.linspace(0, 20, 50_000))]
    noisy, std = signals.sensor_noise(y, rng, ["a", "b"], std={"a": 0.1}, snr={"b": 20.0})
    assert std[0] == 0.1 and np.isclose(std[1], np.std(y[:, 1]) / 20)
    np.testing.assert_allclose(np.std(noisy - y, axis=0), std, rtol=0.02)
    with pytest.raises(InputError, match="unknown channel"):
        signals.sensor_noise(y, rng, ["a", "b"], std={"c": 1.0})


def test_simulated_time_source(tiny):
    src = dict(aircraft=tiny, model="full", sample_rate=50.0,
               noise_std={"alpha": 1e-3, "q": 2e-3, "a_z": 1e-2}, seed=4)
    a = aeframe.get_datasource("simulated-time", **src).load()
    b = aeframe.get_datasource("simulated-time", **src).load()
    c = aeframe.get_datasource("simulated-time", **{**src, "seed": 5}).load()
    np.testing.assert_array_equal(a.outputs, b.outputs)
    assert not np.allclose(a.outputs, c.outputs)
    assert a.output_names == ["alpha", "q", "a_z"] and a.input_names == ["delta"]
    np.testing.assert_allclose(a.noise_std, [1e-3, 2e-3, 1e-2])
    assert a.metadata["input_hold"] == "zoh-mid"
    assert a.metadata["true_values"]["Cz_alpha"] == tiny.derivatives["Cz_alpha"]
    # the record minus its clean part is the sensor noise
    clean = aeframe.get_datasource("simulated-time", **{**src, "noise_std": None}).load()
    resid = a.outputs - clean.outputs
    np.testing.assert_allclose(np.std(resid, axis=0), [1e-3, 2e-3, 1e-2], rtol=0.1)
    sub = aeframe.get_datasource("simulated-time", **{**src, "outputs": ["q"]}).load()
    assert sub.output_names == ["q"]


def test_turbulence_enters_through_alpha(tiny):
    """With the gust the vane reads the aerodynamic angle alpha + w_g/u, and a_z sees the
    gust's lift: y - C x equals C[:, alpha] w_g / u exactly."""
    data = aeframe.get_datasource("simulated-time", aircraft=tiny, model="rigid", sample_rate=50.0,
                                  input={"kind": "doublet", "amplitude": 0.0, "rest": 20.0},
                                  turbulence={"sigma": 2.0, "length": 300.0}, seed=3).load()
    model = aeframe.get_model("rigid", tiny)
    ss = model.statespace()
    x, w_g = data.metadata["true_states"], data.metadata["w_g"]
    assert np.std(w_g) > 0.5 and np.std(x[:, 0]) > 1e-4
    np.testing.assert_allclose(data.outputs - x @ ss.C.T, np.outer(w_g / tiny.airspeed, ss.C[:, 0]),
                               atol=1e-12)


def test_simulated_time_bad_options(tiny):
    with pytest.raises(InputError, match="sample_rate"):
        aeframe.get_datasource("simulated-time", aircraft=tiny, sample_rate=-1).load()
    with pytest.raises(InputError, match="unknown input design"):
        aeframe.get_datasource("simulated-time", aircraft=tiny, input="wiggle").load()
    with pytest.raises(InputError, match="turbulence"):
        aeframe.get_datasource("simulated-time", aircraft=tiny,
                               turbulence={"sigma": 1.0, "scale": 3.0}).load()
    with pytest.raises(InputError, match="outputs"):
        aeframe.get_datasource("simulated-time", aircraft=tiny, outputs=["beta"]).load()


def test_remove_trim(tiny):
    data = aeframe.get_datasource("simulated-time", aircraft=tiny, model="rigid",
                                  sample_rate=20.0).load()
    shifted = aeframe.TimeSeriesData(data.t, data.inputs + 0.03, data.outputs + [0.1, 0.0, -1.0],
                                     data.input_names, data.output_names)
    back = shifted.remove_trim("initial", 0.5)       # the default maneuver starts after 1 s
    np.testing.assert_allclose(back.outputs, data.outputs, atol=1e-12)
    np.testing.assert_allclose(back.inputs, data.inputs, atol=1e-12)
    assert np.isclose(back.metadata["trim"]["a_z"], -1.0)
    with pytest.raises(DataError, match="trim"):
        shifted.remove_trim("median")


@pytest.mark.slow
def test_time_domain_example(tmp_path, capsys):
    import matplotlib
    matplotlib.use("Agg")
    ex = load_example("time_domain")
    results = ex.run(tmp_path, quick=True, seed=1)
    assert (tmp_path / "forest.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "estimate ± std" in out and "Cm_delta" in out
    truth = aeframe.load_aircraft("c2").derivatives
    eq4 = aeframe.equivalent_derivatives(aeframe.load_aircraft("c2"))
    for (model, est), r in results.items():
        if model == "full":          # the data's own model: every estimator near the truth
            z = [abs(r.estimates[n] - truth[n]) / r.std[n] for n in r.parameter_names]
            assert max(z) < 4, (est, z)
        else:                        # the rigid model lands near the Eq. (4) prediction instead
            assert abs(r.estimates["Cm_alpha"] / eq4["Cm_alpha"] - 1) < 0.05, est
    assert {"fd-mle", "ekf", "ukf"} <= {e for _, e in results}


def test_zoh_discretize_is_a_deprecated_alias():
    A, B = np.array([[-1.0, 2.0], [0.0, -3.0]]), np.array([[0.0], [1.0]])
    with pytest.warns(DeprecationWarning, match="lti.discrete.zoh"):
        Phi, Gam = signals.zoh_discretize(A, B, 0.1)
    ref = zoh(A, B, 0.1)
    np.testing.assert_array_equal(Phi, ref[0])
    np.testing.assert_array_equal(Gam, ref[1])
