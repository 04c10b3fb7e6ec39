"""Honest parameter std from ekf/ukf (issue 20 item 3): the coloured-residual covariance on the
innovations of the fixed-parameter filter, and the defaults on recorded data.

References: filterpy's linear ``KalmanFilter`` with scipy's matrix exponential (the innovations
and their central differences), a dense hat-matrix computation (the fit correction of the
autocovariance), td-mle's coloured std on the recorded HFB-320 flight, and Monte-Carlo coverage
against the truth of seeded turbulent simulations.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg

import aeframe
from aeframe.estimation.augmented import AugmentedModel
from aeframe.estimation.filter_bounds import innovation_sensitivities
from aeframe.inference.covariance import fitted_autocovariance_bias
from conftest import FLIGHT, TINY_SPEC, aircraft_toml, load_example

NOISE = {"alpha": 3e-4, "q": 6e-4, "a_z": 6e-3}
TURBULENCE = {"sigma": 0.5, "length": 300.0}


def _quiet(est, model, data, **settings):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", aeframe.EstimationWarning)
        return aeframe.get_estimator(est, **settings).fit(model, data)


@pytest.fixture(scope="module")
def tiny():
    return aeframe.parse_aircraft(aircraft_toml(TINY_SPEC), source="tiny.toml")


def _turbulent(tiny, seed, **kw):
    return aeframe.get_datasource("simulated-time", aircraft=tiny, model="rigid",
                                  sample_rate=12.5, noise_std=NOISE, turbulence=TURBULENCE,
                                  seed=seed, **kw).load()


def _filterpy_innovations(model, theta, data, z0, P0, R, h):
    """Innovations of filterpy's linear KalmanFilter with the parameters at ``theta``
    (discretized by scipy's expm of the hold interval, mid-interval hold as two half steps)."""
    from filterpy.kalman import KalmanFilter

    A, B, C, D = (m[0] for m in model.statespace_batch(np.asarray(theta)[None]))
    ns, nu = B.shape
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((nu, ns + nu))]]) * h)
    Ph, Gh = E[:ns, :ns], E[:ns, ns:]
    f = KalmanFilter(dim_x=ns, dim_z=C.shape[0], dim_u=2 * nu)
    f.x, f.P, f.R, f.Q = z0[:, None].copy(), P0.copy(), R, np.zeros((ns, ns))
    f.F, f.H, f.B = Ph @ Ph, C, np.hstack([Ph @ Gh, Gh])
    y, u = data.outputs, data.inputs
    out = []
    for n in range(y.shape[0]):
        f.update(y[n][:, None] - (D @ u[n])[:, None])
        out.append(f.y[:, 0].copy())
        if n < y.shape[0] - 1:
            f.predict(u=np.r_[u[n], u[n + 1]][:, None])
    return np.array(out)


def test_innovation_sensitivities_match_filterpy_and_its_central_differences(tiny):
    """The batched fixed-parameter filter: its innovations are filterpy's linear Kalman filter's
    (to rounding), its sensitivities the central differences of filterpy's innovations."""
    data = _turbulent(tiny, 3)
    data = aeframe.TimeSeriesData(data.t[:120], data.inputs[:120], data.outputs[:120],
                                  data.input_names, data.output_names, noise_std=data.noise_std,
                                  metadata={"input_hold": "zoh-mid"})
    model = aeframe.get_model("rigid", tiny)
    theta = model.theta0 * 1.05
    sys_ = AugmentedModel(model, [0, 1, 2], "zoh-mid", data.dt, 0, "expm")
    ns, k = sys_.ns, sys_.k
    z0 = np.r_[data.outputs[0, :2], theta]
    P0x = np.diag([3e-4, 6e-4]) ** 2
    P0 = scipy.linalg.block_diag(P0x, np.eye(k))
    R = np.diag(np.array(list(NOISE.values())) ** 2)
    step = 1e-4 * np.abs(theta)
    nu, S, psi = innovation_sensitivities(sys_, theta, step, z0, P0, np.zeros((ns + k,) * 2), R,
                                          data)
    ref = _filterpy_innovations(model, theta, data, z0[:ns], P0x, R, data.dt / 2)
    np.testing.assert_allclose(nu, ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    for j in range(k):
        e = np.zeros(k)
        e[j] = 10 * step[j]                     # a different step: a check, not a copy
        d = (_filterpy_innovations(model, theta + e, data, z0[:ns], P0x, R, data.dt / 2)
             - _filterpy_innovations(model, theta - e, data, z0[:ns], P0x, R, data.dt / 2))
        np.testing.assert_allclose(psi[:, :, j], d / (2 * e[j]), rtol=0,
                                   atol=1e-5 * np.abs(d / (2 * e[j])).max())
    assert S.shape == (120, 3, 3) and np.allclose(S[-1], S[-1].T)


def test_fit_correction_of_the_autocovariance_is_exact_against_the_dense_hat_matrix():
    """E[C_e(m)] + B(m) = the (biased) autocovariance of the errors, with the residuals
    e = (I - S M^-1 G^T) eps of a weighted fit and eps stationary (AR(1) cross covariance)."""
    rng = np.random.default_rng(0)
    N, p, k = 60, 2, 3
    a = rng.standard_normal((p, p))
    C0 = a @ a.T + np.eye(p)
    C = np.array([0.8**m * C0 for m in range(N)])
    Sig = np.zeros((N * p, N * p))
    for i in range(N):
        for j in range(N):
            Sig[i * p:(i + 1) * p, j * p:(j + 1) * p] = C[i - j] if i >= j else C[j - i].T
    S = rng.standard_normal((N, p, k))
    G = np.einsum("ab,nbk->nak", np.diag([2.0, 0.5]), S)
    Sf, Gf = S.reshape(N * p, k), G.reshape(N * p, k)
    Minv = np.linalg.inv(Gf.T @ Sf)
    Im = np.eye(N * p) - Sf @ Minv @ Gf.T
    E = Im @ Sig @ Im.T
    Ce = np.array([sum(E[(l + m) * p:(l + m + 1) * p, l * p:(l + 1) * p] for l in range(N - m)) / N
                   for m in range(N)])
    Ct = np.array([(N - m) / N * C[m] for m in range(N)])
    B = fitted_autocovariance_bias([G], [S], Minv, C)
    assert np.max(np.abs(Ct - Ce)) > 0.05                      # the fit matters here
    np.testing.assert_allclose(Ce + B, Ct, rtol=0, atol=1e-12)


@pytest.mark.parametrize("est", ["ekf", "ukf"])
def test_coloured_covariance_leaves_a_white_record_alone(tiny, est):
    """White sensor noise, correct model: the coloured std is the filter's bound within 10 %
    (the lag rule stops at once); both are reported, with their kinds; the refined estimate
    is where the Gauss-Newton step has shrunk below 0.01 std."""
    data = aeframe.get_datasource("simulated-time", aircraft=tiny, model="rigid",
                                  sample_rate=25.0, noise_std=NOISE, seed=5).load()
    auto = _quiet(est, aeframe.get_model("rigid", tiny), data)
    col = _quiet(est, aeframe.get_model("rigid", tiny), data, covariance="coloured")
    assert auto.covariance_kind == "filter" and auto.covariance_crb is None
    assert col.covariance_kind == "coloured" and col.info["covariance_kind"] == "coloured"
    np.testing.assert_allclose(col.info["theta_filter"], auto.theta, rtol=1e-12)
    # the prediction-error refinement moves a converged filter's estimate by a fraction of its std
    assert np.all(np.abs(col.theta - auto.theta) < 0.3 * np.sqrt(np.diag(col.covariance)))
    assert col.info["refinement_steps"][-1] < 0.01
    ratio = np.sqrt(np.diag(col.covariance) / np.diag(col.covariance_crb))
    assert np.all(np.abs(ratio - 1) < 0.10), ratio
    np.testing.assert_allclose(col.covariance_crb, auto.covariance, rtol=1e-12)
    assert col.info["max_lag"] <= 3
    assert set(col.std_crb) == set(col.parameter_names)


def test_turbulent_record_gets_the_coloured_std_and_its_white_bound(tiny):
    """Dryden turbulence, default settings: the reported std is the coloured one, several times
    the filter's white bound (kept as std_crb); the truth lies inside 3 of the honest std and
    the sandwich form is available on request."""
    data = _turbulent(tiny, 702)
    truth = aeframe.get_model("rigid", tiny).theta0
    r = _quiet("ekf", aeframe.get_model("rigid", tiny), data)
    assert r.covariance_kind == "coloured"
    ratio = np.sqrt(np.diag(r.covariance) / np.diag(r.covariance_crb))
    assert np.all(ratio > 2), ratio
    assert np.all(np.abs(r.theta - truth) < 3 * np.sqrt(np.diag(r.covariance)))
    assert all(r.identifiable.values())
    s = _quiet("ekf", aeframe.get_model("rigid", tiny), data, covariance="sandwich")
    assert s.covariance_kind == "sandwich" and s.covariance_coloured is not None
    np.testing.assert_allclose(s.covariance_coloured, r.covariance, rtol=1e-10)


def test_recorded_record_estimates_biases_and_noise_by_default(tiny):
    """The same samples without a simulation's metadata are a recording: output biases and
    the sensor noise are estimated (no declared noise), and the std is the coloured one; a
    constant offset on a_z comes back as the bias within 3 std."""
    sim = aeframe.get_datasource("simulated-time", aircraft=tiny, model="rigid",
                                 sample_rate=25.0, noise_std=NOISE, seed=8).load()
    rec = aeframe.TimeSeriesData(sim.t, sim.inputs, sim.outputs + [0.0, 0.0, 0.05],
                                 sim.input_names, sim.output_names)
    r_sim = _quiet("ekf", aeframe.get_model("rigid", tiny), sim)
    assert not r_sim.info["biases_estimated"] and r_sim.info["measurement_noise_source"] == "data"
    r = _quiet("ekf", aeframe.get_model("rigid", tiny), rec)
    assert r.info["biases_estimated"] and r.covariance_kind == "coloured"
    assert r.info["measurement_noise_source"].startswith("estimated")
    assert abs(r.info["biases"]["a_z"] - 0.05) < 3 * r.info["bias_std"]["a_z"]
    off = _quiet("ekf", aeframe.get_model("rigid", tiny), rec, biases=False)
    assert not off.info["biases_estimated"]


def test_bad_covariance_setting_is_a_named_error(tiny):
    with pytest.raises(aeframe.InputError, match="covariance"):
        aeframe.get_estimator("ekf", covariance="white").fit(aeframe.get_model("rigid", tiny),
                                                             _turbulent(tiny, 1))


# -- the recorded HFB-320 flight ---------------------------------------------------------------
@pytest.mark.skipif(not (FLIGHT / "hfb320_1_10.asc").is_file(), reason="flight data absent")
@pytest.mark.parametrize("est", ["ekf", "ukf"])
def test_hfb320_default_std_matches_td_mle_coloured_std(est):
    """Issue 20's case: the filter's white bound is 0.22-0.35 x td-mle's coloured std (with
    biases; 0.03 x at the old defaults). At the new defaults (recorded: biases and matched
    sensor noise; refined to the prediction-error optimum; coloured covariance) the std is
    td-mle's within [0.7, 1.3] (measured 0.86-1.17 for both filters: two estimators of the same
    coloured information on 250 samples, whose residuals differ by the filter's state and bias
    updates) and the estimates agree within 0.6 combined std (measured <= 0.20: the refined
    estimate is the optimum of nearly td-mle's criterion); the white bound stays below half."""
    example = load_example("recorded_flight")
    data = example.load(FLIGHT)
    td = _quiet("td-mle", example.model(), data)
    r = _quiet(est, example.model(), data)
    assert r.covariance_kind == "coloured" and r.info["biases_estimated"]
    for n in r.parameter_names:
        ratio = r.std[n] / td.std[n]
        assert 0.7 < ratio < 1.3, (n, ratio)
        assert r.std_crb[n] < 0.5 * td.std[n], n            # the white bound: far too small
        diff = abs(r.estimates[n] - td.estimates[n]) / np.hypot(r.std[n], td.std[n])
        assert diff < 0.6, (n, diff)


# -- Monte Carlo (slow) -----------------------------------------------------------------------
MANOEUVRE_60S = [{"kind": "3211", "amplitude": 0.02, "unit_time": 0.4, "delay": 1.0, "rest": 4.0},
                 {"kind": "multisine", "amplitude": 0.02, "omega_min": 0.5, "omega_max": 30.0,
                  "duration": 60.0, "rest": 8.0}]


def _record(setup, seed):
    if setup == "tiny-36s":      # tests/test_kalman.py's turbulence Monte Carlo, 447 samples
        ac = aeframe.parse_aircraft(aircraft_toml(TINY_SPEC), source="tiny.toml")
        return ac, _turbulent(ac, 700 + seed)
    # tests/test_tdmle.py's: C2, 3-2-1-1 and a 60-s multisine at 25 Hz, 1 m/s Dryden gusts
    return "c2", aeframe.get_datasource(
        "simulated-time", aircraft="c2", model="rigid", seed=1000 + seed, sample_rate=25.0,
        input=MANOEUVRE_60S, noise_snr=50, turbulence={"sigma": 1.0, "length": 533.0}).load()


@pytest.mark.slow
@pytest.mark.parametrize("setup", ["tiny-36s", "c2-76s"])
def test_turbulence_monte_carlo_coverage_of_the_default_ekf(setup):
    """Issue 20's done-when: ekf at its defaults on 30 turbulent simulations (fixed seeds): the
    95 % interval covers the truth in >= 85 % of the replicates for every derivative (measured
    0.867-0.933 on tiny-36s, 0.867-0.967 on c2-76s), where the filter's white bound covers
    0-17 % (it is 4-10 % of the scatter on tiny-36s, 0.4-4 % on c2-76s)."""
    th, sd, crb = [], [], []
    for seed in range(30):
        ac, data = _record(setup, seed)
        r = _quiet("ekf", aeframe.get_model("rigid", ac), data)
        assert r.covariance_kind == "coloured"
        th.append(r.theta)
        sd.append(np.sqrt(np.diag(r.covariance)))
        crb.append(np.sqrt(np.diag(r.covariance_crb)))
    truth = aeframe.get_model("rigid", ac).theta0
    err = np.array(th) - truth
    coverage = np.mean(np.abs(err) < 1.959964 * np.array(sd), axis=0)
    white = np.mean(np.abs(err) < 1.959964 * np.array(crb), axis=0)
    assert np.all(coverage >= 0.85), coverage
    assert np.all(white <= 0.2), white
