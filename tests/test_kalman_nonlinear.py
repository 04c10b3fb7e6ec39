"""ekf and ukf take a NonlinearModel (issue 22 item 3): the parameter-augmented state propagated
by the model's RK4 step, the extended filter's Jacobians from the model's, the unscented
filter's sigma points as one batch.

References: a plain-numpy RK4 step and its central-difference Jacobian written here (the
simulator's chained step Jacobian), a plain-numpy extended Kalman filter of the augmented state
written here (per-step RK4, central-difference transition Jacobian, Joseph update; no aeframe
code), the known truth of simulated records, td-mle on the same record.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

import aeframe
from aeframe.core.errors import DivergenceError, EstimationWarning, ModelError
from aeframe.core.registry import REGISTRY
from aeframe.signals.nonlinear import NonlinearSimulator
from test_nonlinear import BOOK_NAMES, _Bad, _Decay, needs_record

DT = 0.05
TRUTH = np.array([1.3, 1.7, 0.8])
NOISE = np.array([0.02, 0.02])


def _record(model, seed=11, n=400, x0=0.2, hold="zoh"):
    t = DT * np.arange(n)
    u = (np.where((t % 4) < 2, 1.0, -1.0) * (1 + 0.5 * np.sin(0.7 * t)))[:, None]
    # simulated with the hold the filter will assume (the record declares it)
    y = NonlinearSimulator(model, u, DT, hold="zoh" if hold == "zoh" else "average").simulate(
        TRUTH, np.array([x0]))
    z = y + NOISE * np.random.default_rng(seed).standard_normal(y.shape)
    return aeframe.TimeSeriesData(t, u, z, ["delta"], ["x", "x2"], noise_std=NOISE,
                                  metadata={"source": "simulated (test)", "input_hold": hold})


def _fit(name, model, data, **settings):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)
        return aeframe.get_estimator(name, **settings).fit(model, data)


def _vec(res, key="estimates"):
    return np.array([getattr(res, key)[n] for n in ("a", "b", "c")])


# -- the plain-numpy reference -------------------------------------------------------------------
def _f(x, u, a, b, c):
    return -a * x - c * x**3 + b * u


def _rk4(z, u, dt=DT):
    x, (a, b, c) = z[0], z[1:]
    k1 = _f(x, u, a, b, c)
    k2 = _f(x + 0.5 * dt * k1, u, a, b, c)
    k3 = _f(x + 0.5 * dt * k2, u, a, b, c)
    k4 = _f(x + dt * k3, u, a, b, c)
    return np.r_[x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), z[1:]]


def _jac(z, u):
    F = np.empty((4, 4))
    for j in range(4):
        h = 1e-6 * max(abs(z[j]), 1.0)
        zp, zm = z.copy(), z.copy()
        zp[j] += h
        zm[j] -= h
        F[:, j] = (_rk4(zp, u) - _rk4(zm, u)) / (2 * h)
    return F


def _plain_ekf(data, theta0, rel_std=0.5):
    """The extended Kalman filter of z = [x, a, b, c] in plain numpy: update (Joseph form), the
    bound a >= 0, then the RK4 prediction with the central-difference Jacobian (no noise)."""
    y, u = data.outputs, data.inputs[:, 0]
    R = np.diag(NOISE**2)
    z = np.r_[y[0, 0], theta0]
    P = np.diag(np.r_[NOISE[0], rel_std * np.abs(theta0)] ** 2)
    for n in range(len(y)):
        H = np.array([[1.0, 0, 0, 0], [2 * z[0], 0, 0, 0]])
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        z = z + K @ (y[n] - np.array([z[0], z[0] ** 2]))
        IKH = np.eye(4) - K @ H
        P = IKH @ P @ IKH.T + K @ R @ K.T
        z[1] = max(z[1], 0.0)
        if n < len(y) - 1:
            F = _jac(z, u[n])
            z, P = _rk4(z, u[n]), F @ P @ F.T
    return z[1:], P[1:, 1:]


# -- the simulator's one-step map ----------------------------------------------------------------
class _AnalyticDecay(_Decay):
    """_Decay with its Jacobians written out (counted: the filter must use them)."""

    calls = 0

    def jacobian(self, which, x, u, p, t):
        type(self).calls += 1
        X = x[:, 0]
        B = X.size
        if which == "f":
            fx = (-p["a"] - 3 * p["c"] * X**2)[:, None, None]
            fp = np.stack([-X, u[:, 0], -X**3], axis=-1)[:, None, :]
            return fx, fp
        hx = np.stack([np.ones(B), 2 * X], axis=-1)[:, :, None]
        return hx, np.zeros((B, 2, 3))


@pytest.mark.parametrize("model", [_Decay(), _AnalyticDecay()], ids=["numerical", "analytic"])
def test_one_step_and_its_jacobian_equal_the_plain_rk4(model):
    u = np.linspace(-1, 1, 30)[:, None]
    sim = NonlinearSimulator(model, u, DT)
    X = np.array([[0.3], [-0.7]])
    th = np.array([[1.1, 1.9, 0.4], [0.9, 2.2, 0.6]])
    xn, Fx, Fp = sim.step(X, model.values(th), 7, jacobian=True)
    for i in range(2):
        z = np.r_[X[i], th[i]]
        assert xn[i, 0] == pytest.approx(_rk4(z, u[7, 0])[0], rel=1e-14)
        F = _jac(z, u[7, 0])
        assert np.allclose(Fx[i], F[:1, :1], rtol=1e-8, atol=1e-10)
        assert np.allclose(Fp[i], F[:1, 1:], rtol=1e-8, atol=1e-10)
    # the step of a batch is the simulation's step
    y, X_run = sim.run(model.values(th), X, states=True)
    x1, _, _ = sim.step(X, model.values(th), 0)
    assert np.allclose(x1, X_run[:, 1], rtol=1e-14)


# -- ekf and ukf on a nonlinear model ------------------------------------------------------------
def test_ekf_equals_the_plain_numpy_extended_filter():
    m = _Decay()
    data = _record(m)
    res = _fit("ekf", m, data)
    th_ref, P_ref = _plain_ekf(data, m.theta0)
    std = np.sqrt(np.diag(P_ref))
    assert np.all(np.abs(_vec(res) - th_ref) < 1e-5 * std), (_vec(res), th_ref)
    assert np.allclose(_vec(res, "std"), std, rtol=1e-4)
    assert res.info["affine_model"] is False and res.info["jacobian_updates"] == 399


def test_analytic_jacobians_are_used_and_give_the_numerical_result():
    num = _fit("ekf", _Decay(), _record(_Decay()))
    _AnalyticDecay.calls = 0
    ana = _fit("ekf", _AnalyticDecay(), _record(_Decay()))
    assert _AnalyticDecay.calls >= 400            # h at every update, f at every prediction
    assert np.allclose(_vec(ana), _vec(num), rtol=1e-9)
    assert np.allclose(_vec(ana, "std"), _vec(num, "std"), rtol=1e-7)


@pytest.mark.parametrize("hold", ["zoh", "zoh-mid"])
def test_ekf_and_ukf_recover_the_truth_and_agree(hold):
    m = _Decay()
    data = _record(m, hold=hold)
    ekf, ukf = _fit("ekf", m, data), _fit("ukf", m, data)
    for r in (ekf, ukf):
        assert r.converged and np.all(np.abs(_vec(r) - TRUTH) < 3 * _vec(r, "std")), _vec(r)
        assert 1.5 < r.info["mean_nis"] < 2.5
    assert np.all(np.abs(_vec(ekf) - _vec(ukf)) < 0.1 * _vec(ekf, "std"))


def test_ukf_propagates_every_sigma_point_in_one_batch():
    """One RK4 step (four calls of f, each over all 2L + 1 sigma points) per prediction."""
    class Counted(_Decay):
        batches: list[int] = []

        def f(self, x, u, p, t):
            type(self).batches.append(x.shape[0])
            return super().f(x, u, p, t)

    data = _record(_Decay(), n=50)
    Counted.batches = []
    _fit("ukf", Counted(), data)
    assert len(Counted.batches) == 4 * 49 and set(Counted.batches) == {2 * 4 + 1}


def test_a_model_registered_in_a_session_is_fitted_by_td_mle_and_ekf():
    name = "test-decay-kalman"
    aeframe.register("model", name)(type("SessionDecayKalman", (_Decay,), {}))
    try:
        m = aeframe.get_model(name)
        data = _record(m, seed=5)
        td = _fit("td-mle", m, data)
        ekf = _fit("ekf", aeframe.get_model(name), data)
        ukf = _fit("ukf", aeframe.get_model(name), data)
        assert td.converged and ekf.converged and ukf.converged
        assert ekf.model_name == name
        for r in (td, ekf, ukf):
            assert np.all(np.abs(_vec(r) - TRUTH) < 3 * _vec(r, "std")), (r.estimator_name, _vec(r))
        combined = np.hypot(_vec(td, "std"), _vec(ekf, "std"))
        assert np.all(np.abs(_vec(ekf) - _vec(td)) < 2 * combined)
    finally:
        REGISTRY.unregister("model", name)


# -- named errors through the filter ---------------------------------------------------------------
@pytest.mark.parametrize("estimator", ["ekf", "ukf"])
@pytest.mark.parametrize("mode", ["shape", "nan", "diverge"])
def test_a_misbehaving_f_in_the_filter_is_the_simulators_named_error(estimator, mode):
    m = _Bad()
    m.mode = mode
    t = DT * np.arange(400)
    data = aeframe.TimeSeriesData(t, np.zeros((400, 1)) + 0.1 * np.sin(t)[:, None],
                                  np.ones((400, 2)) + 0.01 * np.cos(3 * t)[:, None],
                                  ["delta"], ["x", "x2"], noise_std=[0.01, 0.01],
                                  metadata={"source": "test", "input_hold": "zoh"})
    err = {"shape": ModelError, "nan": ModelError, "diverge": DivergenceError}[mode]
    # a filter that does not correct its state (tiny initial uncertainty): the simulation's path
    with pytest.raises(err) as info:
        _fit(estimator, m, data, initial_std={"a": 1e-9, "b": 1e-9, "c": 1e-9},
             initial_state_std=1e-9)
    text = str(info.value)
    assert "_Bad" in text and "Fix:" in text
    # the simulator on the same record, from the same (first-sample) state: the same error
    with pytest.raises(err) as ref:
        NonlinearSimulator.from_record(m, data).simulate(None, data.outputs[0, :1])
    when = re.compile(r"(?:at|diverged at) t = ([0-9.]+) s")
    assert when.search(text).group(1) == when.search(str(ref.value)).group(1)
    if mode == "shape":
        assert re.search(r"f\(x, u, p, t\) returned shape \((\d+),\) at t = 0 s; expected \(\1, 1\)",
                         text)
    elif mode == "nan":
        assert "non-finite value for 'x'" in text and "at finite state {x=1.01}" in text
        assert 0.95 < float(when.search(text).group(1)) < 1.05
    else:       # x(t) = 1 / (1/x0 - a t): gone by t = 1 s
        assert "diverged at t = " in text and "state 'x'" in text
        assert 0.8 < float(when.search(text).group(1)) <= 1.1


# -- the HFB-320 record ----------------------------------------------------------------------------
def _cli_fit(estimator, **settings):
    """``aeframe fit hfb320_1_10.asc --model nonlinear-longitudinal`` (docs/nonlinear_models.md)."""
    from aeframe.studies.fitting import fit_file
    from test_nonlinear import AIRCRAFT, CHANNELS, RECORD, book
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)
        return fit_file(RECORD, AIRCRAFT, channels=CHANNELS, model="nonlinear-longitudinal",
                        model_options={"reference_speed": book.V0}, estimator=estimator,
                        settings=settings)


@pytest.fixture(scope="module")
def hfb320_td_mle():
    return _cli_fit("td-mle", estimate_x0=False, estimate_bias=False).result


@needs_record
@pytest.mark.parametrize("estimator", ["ekf", "ukf"])
def test_hfb320_filters_agree_with_td_mle(estimator, hfb320_td_mle):
    """The whole record, nonlinear-longitudinal from the aircraft file's starting values: td-mle
    as the CLI fits it (x0 the first sample, no biases, R relaxed; its default colour-corrected
    bounds) and the filter in the same set-up -- its sensor noise td-mle's relaxed R, its
    initial state the first sample, held (no process noise: the same output-error model) --
    agree within 2 combined standard errors on all 11 coefficients. Refined to the optimum of
    its own innovations (no process noise, the initial state held: the output-error criterion)
    and with the coloured bound on those innovations, the filter reproduces td-mle, an
    independent implementation (simulation + Levenberg-Marquardt), to 0.01 combined std with
    the same std (measured: <= 0.0044 std, std ratio 1.00); its own (white) covariance is
    0.15-0.27 of that."""
    td = hfb320_td_mle
    sig = dict(zip(td.info["output_names"], np.sqrt(td.info["noise_variance"]).tolist(),
                   strict=True))
    # biases=False: td-mle's set-up has none (on a record the filters' default estimates them)
    out = _cli_fit(estimator, measurement_noise=sig, initial_state_std=1e-6, biases=False)
    res = out.result
    assert res.converged and res.info["n_samples"] == 601
    assert res.info["nis_band_95"][0] < res.info["mean_nis"] < 1.2 * res.info["nis_band_95"][1]
    names = list(BOOK_NAMES)
    e_f, s_f = np.array([res.estimates[n] for n in names]), np.array([res.std[n] for n in names])
    e_t, s_t = np.array([td.estimates[n] for n in names]), np.array([td.std[n] for n in names])
    miss = np.abs(e_f - e_t) / np.hypot(s_f, s_t)
    assert miss.max() < 0.01, dict(zip(names, miss.round(4), strict=True))
    assert res.covariance_kind == "coloured"
    np.testing.assert_allclose(s_f, s_t, rtol=0.02)
    own = np.array([res.std_crb[n] for n in names]) / s_t
    assert np.all(own < 0.35), own
    assert out.check.output_names and min(m["fit_percent"] for m in out.check.metrics.values()) > 50


def _coloured_record(model, seed, rho=0.9, n=400):
    """The _record manoeuvre with AR(1) sensor noise (correlation rho per sample): what a
    filter's white bound does not describe."""
    t = DT * np.arange(n)
    u = (np.where((t % 4) < 2, 1.0, -1.0) * (1 + 0.5 * np.sin(0.7 * t)))[:, None]
    y = NonlinearSimulator(model, u, DT, hold="zoh").simulate(TRUTH, np.array([0.2]))
    w = np.random.default_rng(seed).standard_normal(y.shape)
    e = np.empty_like(w)
    e[0] = w[0]
    for i in range(1, n):
        e[i] = rho * e[i - 1] + np.sqrt(1 - rho**2) * w[i]
    return aeframe.TimeSeriesData(t, u, y + NOISE * e, ["delta"], ["x", "x2"], noise_std=NOISE,
                                  metadata={"source": "test record", "input_hold": "zoh"})


@pytest.mark.slow
@pytest.mark.parametrize("estimator", ["ekf", "ukf"])
def test_coloured_bound_of_a_nonlinear_filter_covers(estimator):
    """30 records with AR(1) noise (rho 0.9) on the nonlinear _Decay model: the coloured bound
    on the fixed-parameter filter's innovations covers the truth in >= 80 % per parameter
    (measured 0.87-0.97) with scatter / reported std 0.75-1.4 (1.07-1.27), where the filter's
    own covariance is 3.4-3.8x too small (coverage 30-40 %)."""
    m = _Decay()
    est, sd, own = [], [], []
    for s in range(30):
        r = _fit(estimator, m, _coloured_record(m, 100 + s), covariance="coloured",
                 measurement_noise={"x": NOISE[0], "x2": NOISE[1]})
        assert r.covariance_kind == "coloured"
        est.append(_vec(r))
        sd.append(_vec(r, "std"))
        own.append(_vec(r, "std_crb"))
    E, S, O = np.array(est), np.array(sd), np.array(own)
    scatter = E.std(axis=0, ddof=1)
    cover = np.mean(np.abs(E - TRUTH) <= 1.96 * S, axis=0)
    assert np.all(cover >= 0.8), cover
    assert np.all((scatter / S.mean(0) > 0.75) & (scatter / S.mean(0) < 1.4)), scatter / S.mean(0)
    assert np.all(scatter / O.mean(0) > 2.0), scatter / O.mean(0)
