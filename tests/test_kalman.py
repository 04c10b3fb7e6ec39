"""ekf and ukf on the parameter-augmented state. References: the truth of seeded simulations,
fd-mle's Cramér-Rao bound on the same record, finite differences, chi-square statistics."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

import aeframe
from aeframe.core.errors import DataError, InputError
from aeframe.lti.discrete import expm_small
from aeframe_plugins.kalman import AugmentedModel, chi2_quantile

NOISE = {"alpha": 3e-4, "q": 6e-4, "a_z": 6e-3}


@pytest.fixture(scope="module")
def record():
    from conftest import TINY_SPEC, aircraft_toml

    ac = aeframe.parse_aircraft(aircraft_toml(TINY_SPEC), source="tiny.toml")
    data = aeframe.get_datasource("simulated-time", aircraft=ac, model="full", sample_rate=50.0,
                                  noise_std=NOISE, seed=21).load()
    return ac, data


def _start(ac, factor=1.15, name="full", **options):
    truth = aeframe.get_model(name, ac).theta0
    values = dict(zip(aeframe.RIGID_DERIVATIVES, truth * factor, strict=True))
    return aeframe.get_model(name, ac, values=values, **options), truth


def _fit(est, model, data, **settings):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", aeframe.EstimationWarning)
        return aeframe.get_estimator(est, **settings).fit(model, data)


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_filters_converge_to_truth_within_3_sigma(record, name):
    ac, data = record
    model, truth = _start(ac, 1.15)
    r = _fit(name, model, data, initial_std=0.3)
    assert r.converged and r.parameter_names == list(aeframe.RIGID_DERIVATIVES)
    z = (r.theta - truth) / np.sqrt(np.diag(r.covariance))
    assert np.all(np.abs(z) < 3), z
    # the start was 15 % off: the estimate is far closer
    assert np.all(np.abs(r.theta / truth - 1) < 0.03)
    # a correct model with the right noise: NIS averages near the number of outputs
    assert 0.8 * 3 < r.info["mean_nis"] < 1.2 * 3
    assert np.shape(r.info["theta_history"]) == (data.n_samples, 6)
    json.dumps(r.to_dict())                          # histories are plain lists


def test_ekf_covariance_matches_fd_mle_cramer_rao_bound(record):
    """Two estimators, two domains, one record: the filter's final covariance and the
    frequency-domain Cramér-Rao bound agree (both approximate the same information)."""
    ac, data = record
    model, truth = _start(ac, 1.0)
    ekf = _fit("ekf", model, data, initial_std=1.0)
    fdm = _fit("fd-mle", _start(ac, 1.0)[0], data, noise="known")
    ratio = np.sqrt(np.diag(ekf.covariance) / np.diag(fdm.covariance))
    assert ekf.covariance_kind == "filter"          # white simulated record: the exact bound
    assert np.all((ratio > 0.7) & (ratio < 1.3)), ratio
    assert np.all(np.abs(ekf.theta - fdm.theta) < 2 * np.sqrt(np.diag(fdm.covariance)))


def test_rk4_and_expm_propagation_agree(record):
    ac, data = record
    a = _fit("ekf", _start(ac)[0], data, propagation="expm")
    b = _fit("ekf", _start(ac)[0], data, propagation="rk4")
    sd = np.sqrt(np.diag(a.covariance))
    # RK4's truncation error at 50 Hz (omega h = 0.25 for the 25 rad/s mode) shifts the estimate
    # by a fraction of its uncertainty; the exact propagation has none
    assert np.all(np.abs(a.theta - b.theta) < 0.5 * sd)


def test_jacobians_against_finite_differences(record):
    ac, data = record
    model, _ = _start(ac, 1.1)
    rng = np.random.default_rng(0)
    for prop in ("expm", "rk4"):
        sys = AugmentedModel(model, [0, 1, 2], "zoh-mid", 0.02, 3, prop)
        z = np.r_[1e-2 * rng.standard_normal(sys.ns), model.theta0, 1e-3 * rng.standard_normal(3)]
        u0, u1 = np.array([0.01]), np.array([-0.02])
        H = sys.H(z, u0)
        _, F = sys.propagate(z, u0, u1)
        Hn, Fn = np.zeros_like(H), np.zeros_like(F)
        for i in range(z.size):
            h = 1e-6 * max(abs(z[i]), 1e-2)
            zp, zm = z.copy(), z.copy()
            zp[i] += h
            zm[i] -= h
            Hn[:, i] = (sys.h(zp, u0) - sys.h(zm, u0)) / (2 * h)
            Fn[:, i] = (sys.propagate(zp, u0, u1)[0] - sys.propagate(zm, u0, u1)[0]) / (2 * h)
        np.testing.assert_allclose(H, Hn, rtol=1e-6, atol=1e-9 * np.max(np.abs(H)))
        ns = sys.ns
        # state block: exact for both; parameter block: exact for rk4, the local linearization
        # (O(dt^2) relative) for expm
        np.testing.assert_allclose(F[:, :ns], Fn[:, :ns], rtol=1e-6, atol=1e-9)
        tol = 1e-6 if prop == "rk4" else 5e-2
        blk, ref = F[:ns, ns:ns + sys.k], Fn[:ns, ns:ns + sys.k]
        assert np.max(np.abs(blk - ref)) < tol * np.max(np.abs(ref))


def test_expm_small_matches_scipy():
    import scipy.linalg

    rng = np.random.default_rng(4)
    for scale in (1e-3, 0.3, 4.0, 40.0):
        M = scale * rng.standard_normal((9, 9))
        ref = scipy.linalg.expm(M)
        assert np.max(np.abs(expm_small(M) - ref)) < 1e-12 * np.max(np.abs(ref))


def test_smoother(record):
    ac, data = record
    r = _fit("ekf", _start(ac)[0], data, smoother=True, parameter_noise=1e-6)
    info = {k: np.asarray(v) if isinstance(v, list) else v for k, v in r.info.items()}
    xt = data.metadata["true_states"]
    filt = np.sqrt(np.mean((info["state_history"] - xt) ** 2, axis=0))
    smth = np.sqrt(np.mean((info["smoothed_state_history"] - xt) ** 2, axis=0))
    assert np.all(smth[:2] < filt[:2])                            # alpha, q better smoothed
    assert np.all(info["smoothed_theta_std_history"] <= info["theta_std_history"] * (1 + 1e-6))
    np.testing.assert_allclose(info["smoothed_theta_history"][-1], r.theta)


def test_biases_are_estimated(record):
    ac, data = record
    shifted = aeframe.TimeSeriesData(data.t, data.inputs, data.outputs + [2e-3, 0.0, 0.05],
                                     data.input_names, data.output_names, noise_std=data.noise_std,
                                     metadata=dict(data.metadata))
    r = _fit("ekf", _start(ac, 1.0)[0], shifted, biases=True, bias_std=0.1)
    b, sb = r.info["biases"], r.info["bias_std"]
    for name, true in (("alpha", 2e-3), ("q", 0.0), ("a_z", 0.05)):
        assert abs(b[name] - true) < 4 * sb[name]


def test_bad_inputs_are_named_errors(record):
    ac, data = record
    model = aeframe.get_model("rigid", ac)
    fd = data.to_frequency_data()
    with pytest.raises(DataError, match="time histories"):
        aeframe.get_estimator("ekf").fit(model, fd)
    with pytest.raises(InputError, match="propagation"):
        aeframe.get_estimator("ekf", propagation="euler").fit(model, data)
    with pytest.raises(InputError, match="measurement noise"):
        aeframe.get_estimator("ukf", measurement_noise={"alpha": -1.0}).fit(model, data)
    with pytest.raises(InputError, match="unknown item"):
        aeframe.get_estimator("ekf", initial_std={"Cz_beta": 1.0}).fit(model, data)
    other = aeframe.TimeSeriesData(data.t, data.inputs, data.outputs[:, :1], ["delta"], ["beta"])
    with pytest.raises(DataError, match="share none"):
        aeframe.get_estimator("ekf").fit(model, other)


def test_history_plot_and_summary(record, tmp_path):
    from aeframe_plugins.kalman import plot_history, plot_innovations

    ac, data = record
    r = _fit("ekf", _start(ac, 1.1, name="rigid")[0], data)
    fig, ax = plot_history(r, true_values=dict(zip(r.parameter_names,
                                                   aeframe.get_model("rigid", ac).theta0,
                                                   strict=True)))
    fig.savefig(tmp_path / "hist.png")
    fig2, _ = plot_innovations(r)
    fig2.savefig(tmp_path / "innov.png")
    assert (tmp_path / "hist.png").stat().st_size > 1000
    assert "Cm_q" in r.summary()


@pytest.mark.slow
def test_averaged_nees_inside_chi_square_band():
    """Seeded runs, each from an initial guess drawn from the filter's own initial distribution:
    the final parameter NEES, averaged over runs, lies in its 95 % chi-square band."""
    from conftest import TINY_SPEC, aircraft_toml

    ac = aeframe.parse_aircraft(aircraft_toml(TINY_SPEC), source="tiny.toml")
    truth = aeframe.get_model("rigid", ac).theta0
    init_sd = 0.05 * np.abs(truth)
    runs, nees = 24, []
    rng = np.random.default_rng(123)
    for seed in range(runs):
        data = aeframe.get_datasource("simulated-time", aircraft=ac, model="rigid",
                                      sample_rate=25.0, noise_std=NOISE, seed=1000 + seed).load()
        start = truth + init_sd * rng.standard_normal(truth.size)
        model = aeframe.get_model("rigid", ac, values=dict(zip(aeframe.RIGID_DERIVATIVES, start,
                                                               strict=True)))
        r = _fit("ekf", model, data,
                 initial_std=dict(zip(aeframe.RIGID_DERIVATIVES, init_sd, strict=True)))
        nees.append(r.info["nees_theta"])
    k = truth.size
    lo, hi = chi2_quantile(0.025, runs * k) / runs, chi2_quantile(0.975, runs * k) / runs
    assert lo < np.mean(nees) < hi, (np.mean(nees), lo, hi)


def test_statespace_jacobian_against_finite_differences(tiny):
    """Model.statespace_jacobian for affine (rigid derivatives) and non-affine (a modal frequency)
    free parameters, vs central differences of Model.statespace."""
    model = aeframe.get_model("full", tiny, free=["Cm_alpha", "omega_1", "zeta_2"])
    theta = model.theta0 * np.array([1.1, 0.95, 1.3])
    jac = model.statespace_jacobian(theta)
    for k in range(theta.size):
        h = 1e-6 * abs(theta[k])
        tp, tm = theta.copy(), theta.copy()
        tp[k] += h
        tm[k] -= h
        sp, sm = model.statespace(tp), model.statespace(tm)
        for j, m in enumerate("ABCD"):
            fd = (np.asarray(getattr(sp, m)) - np.asarray(getattr(sm, m))) / (2 * h)
            np.testing.assert_allclose(jac[j][k], fd, rtol=1e-6, atol=1e-7 * max(1.0, np.abs(fd).max()))


# ---------------------------------------------------------------------------------------------
# filterpy's public interface, exact discretization
# ---------------------------------------------------------------------------------------------


def test_kalman_uses_filterpy_through_its_public_interface_only():
    """No filterpy class is subclassed, no method overridden, no private attribute touched."""
    import ast
    import inspect

    import aeframe_plugins.kalman as kalman
    from aeframe.estimation import filters, smoother

    tree = ast.parse("\n".join(inspect.getsource(m) for m in (kalman, filters, smoother)))
    bases = {ast.unparse(b) for node in ast.walk(tree) if isinstance(node, ast.ClassDef)
             for b in node.bases}
    assert not bases & {"ExtendedKalmanFilter", "UnscentedKalmanFilter", "KalmanFilter"}, bases
    names = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    for private in ("predict_x", "compute_process_sigmas", "_log_likelihood", "_likelihood",
                    "_mahalanobis", "cross_variance", "_I", "_dt"):
        assert private not in names, private


@pytest.mark.parametrize("hold", ["zoh", "zoh-mid"])
@pytest.mark.parametrize("free", [None, ["Cm_alpha", "omega_1", "zeta_2"]])
def test_transition_jacobian_is_exact(record, hold, free):
    """The parameter block of F is the exact derivative of the exact propagation (Van Loan blocks
    of the exponential), for affine and non-affine parameters: central differences agree to
    1e-6 (the local linearization used before was only O(dt^2) accurate)."""
    ac, _ = record
    model = (aeframe.get_model("full", ac, free=free) if free else _start(ac, 1.1)[0])
    rng = np.random.default_rng(1)
    sys = AugmentedModel(model, [0, 1, 2], hold, 0.02, 0, "expm", jacobian_tol=0.0)
    z = np.r_[1e-2 * rng.standard_normal(sys.ns), model.theta0 * 1.05]
    u0, u1 = np.array([0.01]), np.array([-0.02])
    _, F = sys.propagate(z, u0, u1)
    ns, k = sys.ns, sys.k

    def central(i, h):
        zp, zm = z.copy(), z.copy()
        zp[i] += h
        zm[i] -= h
        return (sys.propagate(zp, u0, u1)[0] - sys.propagate(zm, u0, u1)[0])[:ns] / (2 * h)

    for i in range(ns, ns + k):
        h = 1e-3 * max(abs(z[i]), 1e-2)
        fd = (4 * central(i, h / 2) - central(i, h)) / 3          # Richardson: O(h^4)
        np.testing.assert_allclose(F[:ns, i], fd, rtol=1e-6, atol=1e-7 * np.max(np.abs(fd)))


def test_balanced_step_matrices_match_scipy_expm():
    """C2's full model (modal rows with entries ~1e3): the balanced series equals
    scipy.linalg.expm of the unbalanced hold-interval matrix."""
    import scipy.linalg

    model = aeframe.get_model("full", "c2")
    sys = AugmentedModel(model, [0, 1, 2], "zoh-mid", 0.01, 0, "expm")
    for f in (1.0, 1.3, 0.6):
        th = model.theta0 * f
        Phi, Gam = sys.step_matrices(th)
        A, B, _, _ = sys.matrices(th)
        ns, nu = B.shape
        M = np.zeros((ns + nu, ns + nu))
        M[:ns, :ns], M[:ns, ns:] = A * 0.005, B * 0.005
        E = scipy.linalg.expm(M)
        np.testing.assert_allclose(Phi, E[:ns, :ns], rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(Gam, E[:ns, ns:], rtol=1e-12, atol=1e-13 * np.abs(E[:ns, ns:]).max())


def test_cached_derivatives_change_the_estimate_by_a_negligible_fraction_of_its_std(record):
    ac, data = record
    a = _fit("ekf", _start(ac)[0], data)
    b = _fit("ekf", _start(ac)[0], data, jacobian_tol=0.0)
    assert b.info["jacobian_updates"] >= data.n_samples - 1 > a.info["jacobian_updates"]
    sd = np.sqrt(np.diag(b.covariance))
    assert np.all(np.abs(a.theta - b.theta) < 1e-3 * sd)
    np.testing.assert_allclose(np.sqrt(np.diag(a.covariance)), sd, rtol=1e-3)


def test_turbulence_without_process_noise_is_flagged_and_estimating_it_is_honest(tiny):
    """Dryden turbulence as unmodelled process noise: a white-noise filter is overconfident and
    says so (mean NIS above its band); with the process noise estimated, the NIS is inside its
    band and the truth inside 3 std."""
    data = aeframe.get_datasource("simulated-time", aircraft=tiny, model="rigid", sample_rate=12.5,
                                  noise_std=NOISE, turbulence={"sigma": 0.5, "length": 300.0},
                                  seed=701).load()
    truth = aeframe.get_model("rigid", tiny).theta0
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always", aeframe.EstimationWarning)
        white = aeframe.get_estimator("ekf", initial_std=0.3, covariance="filter").fit(
            aeframe.get_model("rigid", tiny), data)
    caught = [str(w.message) for w in rec]
    assert any("NIS" in w and "above its 95 % chi-square band" in w for w in caught), caught
    assert any("parameter NEES" in w for w in caught), caught          # truth is known here
    est = _fit("ekf", aeframe.get_model("rigid", tiny), data, initial_std=0.3,
               state_noise="estimate")
    lo, hi = est.info["nis_band_95"]
    assert white.info["mean_nis"] > 10 * hi
    assert lo <= est.info["mean_nis"] <= hi
    assert est.info["process_noise_source"].startswith("estimated")
    z = (est.theta - truth) / np.sqrt(np.diag(est.covariance))
    assert np.all(np.abs(z) < 3), z
    assert not any("NIS" in w for w in est.warnings)


@pytest.mark.slow
def test_turbulence_monte_carlo_nees_with_estimated_process_noise():
    """16 seeded records with Dryden turbulence (sigma 0.5 m/s, L 300 m) as unmodelled process
    noise: the white-noise filter's parameter NEES averages hundreds of times its chi-square band
    and every run is flagged; with the process noise estimated the NEES averaged over the runs
    lies inside the band of the mean of 16 chi2(6). The equation-error warning (a sensor noise
    estimated below PINNED_FRACTION of its start) does not fire on these honest records (it does
    on the HFB-320 record, test_kalman_flight): measured 0 of 16."""
    from aeframe_plugins.kalman import chi2_mean_band
    from conftest import TINY_SPEC, aircraft_toml

    ac = aeframe.parse_aircraft(aircraft_toml(TINY_SPEC), source="tiny.toml")
    truth = aeframe.get_model("rigid", ac).theta0
    runs = 16
    nees = {"white": [], "estimate": []}
    flagged = 0
    for seed in range(runs):
        data = aeframe.get_datasource("simulated-time", aircraft=ac, model="rigid",
                                      sample_rate=12.5, noise_std=NOISE,
                                      turbulence={"sigma": 0.5, "length": 300.0},
                                      seed=700 + seed).load()
        for key, settings in (("white", {"covariance": "filter"}),
                              ("estimate", {"state_noise": "estimate"})):
            r = _fit("ekf", aeframe.get_model("rigid", ac), data, initial_std=0.3, **settings)
            e = r.theta - truth
            nees[key].append(float(e @ np.linalg.solve(r.covariance, e)))
            if key == "white":
                flagged += any("above its 95 % chi-square band" in w for w in r.warnings)
            else:
                assert not any("equation-error regime" in w for w in r.warnings), seed
    lo, hi = chi2_mean_band(runs, truth.size)
    assert np.mean(nees["white"]) > 100 * hi
    assert flagged == runs
    assert lo < np.mean(nees["estimate"]) < hi, (np.mean(nees["estimate"]), lo, hi)


# ---------------------------------------------------------------------------------------------
# model structure: constant and measured inputs, delays, channel checks
# ---------------------------------------------------------------------------------------------
HFB = "examples/aircraft/hfb320.toml"


@pytest.fixture(scope="module")
def longitudinal_record():
    return aeframe.get_datasource(
        "simulated-time", aircraft=HFB, model="rigid",
        model_options={"rigid_body": "longitudinal"},
        values={"Cx_alpha": 0.3, "Cz_V": -0.3, "Cm_V": 0.05, "Cx_V": -0.05}, sample_rate=20,
        input={"kind": "3211", "amplitude": 0.02, "unit_time": 1.0, "delay": 1.0, "rest": 3.0},
        noise_snr=30, seed=2).load()


def test_constant_and_measured_inputs_are_supplied_and_propagated_exactly(longitudinal_record):
    """A model with measured V, theta and an offset Cm_0 (constant input): the record's V and
    theta channels become inputs, const is a column of ones, and one mid-interval step is the
    two half steps u_n, u_n+1 of scipy's exponential of the model's own state space."""
    import scipy.linalg

    from aeframe_plugins.kalman import as_time_data

    data = longitudinal_record
    model = aeframe.get_model("rigid", HFB, rigid_body="longitudinal",
                              measured_inputs=["V", "theta"], biases=["Cm_0"])
    d, out_idx = as_time_data(data, model)
    assert d.input_names == model.input_names == ["delta", "V", "theta", "const"]
    assert d.output_names == ["alpha", "q", "a_z", "a_x"]       # V, theta used as inputs
    np.testing.assert_array_equal(d.inputs[:, 1], data.outputs[:, data.output_names.index("V")])
    np.testing.assert_array_equal(d.inputs[:, 2],
                                  data.outputs[:, data.output_names.index("theta")])
    np.testing.assert_array_equal(d.inputs[:, 3], 1.0)

    sys = AugmentedModel(model, out_idx, "zoh-mid", d.dt, 0, "expm")
    th = model.theta0 * 1.05
    th[model.free_names.index("Cm_0")] = 2e-3
    rng = np.random.default_rng(3)
    x = 1e-2 * rng.standard_normal(sys.ns)
    n = 40
    u0, u1 = d.inputs[n], d.inputs[n + 1]
    zn, _ = sys.propagate(np.r_[x, th], u0, u1)
    ss = model.statespace(th)
    ns, nu = ss.B.shape
    M = np.zeros((ns + nu, ns + nu))
    M[:ns, :ns], M[:ns, ns:] = ss.A * d.dt / 2, ss.B * d.dt / 2
    E = scipy.linalg.expm(M)
    Phi, Gam = E[:ns, :ns], E[:ns, ns:]
    ref = Phi @ (Phi @ x + Gam @ u0) + Gam @ u1
    np.testing.assert_allclose(zn[:ns], ref, rtol=1e-10, atol=1e-13)
    np.testing.assert_array_equal(zn[ns:], th)                   # parameters constant


def test_model_structure_errors(longitudinal_record):
    data = longitudinal_record
    lon = aeframe.get_model("rigid", HFB, rigid_body="longitudinal")
    delayed = aeframe.get_model("rigid", HFB, rigid_body="longitudinal", delays=["delta"])
    with pytest.raises(InputError, match="input delays") as exc:
        aeframe.get_estimator("ekf").fit(delayed, data)
    assert exc.value.field == "delays"
    # a channel the model neither predicts nor takes as an input is an error, never dropped
    extra = aeframe.TimeSeriesData(data.t, data.inputs, np.c_[data.outputs, data.outputs[:, :1]],
                                   data.input_names, [*data.output_names, "beta"],
                                   metadata=dict(data.metadata))
    with pytest.raises(DataError, match=r"\['beta'\] are not outputs"):
        aeframe.get_estimator("ukf").fit(lon, extra)
    with pytest.raises(InputError, match="needs a model object"):
        aeframe.get_estimator("ekf").fit("rigid", data)
    with pytest.raises(InputError, match="propagation"):
        aeframe.get_estimator("ekf", propagation="euler").check_settings()
    with pytest.raises(InputError, match="noise_method"):
        aeframe.get_estimator("ukf", noise_method="bogus").check_settings()


# ---------------------------------------------------------------------------------------------
# model adequacy of the filters: innovation whiteness and the NIS band on every result
# ---------------------------------------------------------------------------------------------
def _tiny_fits(est, kind, seeds, rate, **settings):
    from conftest import TINY_SPEC, aircraft_toml

    ac = aeframe.parse_aircraft(aircraft_toml(TINY_SPEC), source="tiny.toml")
    out = []
    for seed in seeds:
        data = aeframe.get_datasource("simulated-time", aircraft=ac, model=kind, sample_rate=rate,
                                      noise_std=NOISE, seed=seed).load()
        out.append(_fit(est, aeframe.get_model("rigid", ac), data, initial_std=0.3, **settings))
    return out


@pytest.mark.slow
def test_correct_filter_passes_the_adequacy_checks_at_their_false_alarm_rate():
    """Rigid model on 20 seeded rigid-model records (sensor noise known): the innovation
    Ljung-Box p-values are uniform (their mean within 3.3 standard errors of 1/2: 60 values), and
    at least 18 of the 20 results carry no model-adequacy warning (the checks' false-alarm rate
    is 1 % for whiteness plus 5 % for the NIS band)."""
    from aeframe.inference.diagnostics import ADEQUACY_PREFIX

    fits = _tiny_fits("ekf", "rigid", range(1000, 1020), 25.0)
    p = np.array([c["p_value"] for r in fits for c in r.adequacy["checks"]
                  if c["name"] == "whiteness:ljung_box"])
    assert p.size == 60
    assert abs(p.mean() - 0.5) < 3.3 * np.sqrt(1 / 12 / p.size), p.mean()
    flagged = [r.flagged for r in fits]
    assert sum(flagged) <= 2, flagged
    for r in fits:
        assert r.flagged == any(w.startswith(ADEQUACY_PREFIX) for w in r.warnings)
        assert {c["name"] for c in r.adequacy["checks"]} == {
            "whiteness:ljung_box", "whiteness:mcleod_li", "nis_band"}


@pytest.mark.parametrize("est", ["ekf", "ukf"])
def test_misspecified_filter_is_flagged_and_the_study_counts_it(est):
    """The rigid model filtering records of the full (flexible) aircraft at 50 Hz: the modes'
    response left in the innovations makes them coloured; every result is flagged, the flag
    names the whiteness failure per output, and a study job counts it (``flagged``)."""
    from aeframe.inference.diagnostics import ADEQUACY_PREFIX
    from aeframe.studies.report import job_flagged

    fits = _tiny_fits(est, "full", range(1000, 1003), 50.0)
    for r in fits:
        assert r.flagged
        msgs = [w for w in r.warnings if w.startswith(ADEQUACY_PREFIX)]
        assert any("not white across time" in w for w in msgs), msgs
        assert job_flagged(json.loads(json.dumps(r.to_dict(), default=float)))


def test_too_much_given_process_noise_is_an_adequacy_flag():
    """Process noise given a hundred times too large for a record without any: the filter is
    underconfident, mean NIS below its band, which is a model-adequacy warning; and the
    innovations of a gain that is not the optimal one are correlated in time (Mehra's test), so
    the whiteness check fails on the states' channels alpha and q too."""
    (r,) = _tiny_fits("ekf", "rigid", [1000], 25.0, state_noise={"alpha": 1e-3, "q": 1e-2})
    nis = [c for c in r.adequacy["checks"] if c["name"] == "nis_band"][0]
    assert nis["failed"] and r.info["mean_nis"] < r.info["nis_band_95"][0]
    assert any(w.startswith("model adequacy: mean NIS") and "below" in w for w in r.warnings)
    bad = {c["channel"] for c in r.adequacy["checks"]
           if c["name"] == "whiteness:ljung_box" and c["failed"]}
    assert {"alpha", "q"} <= bad
    (off,) = _tiny_fits("ekf", "rigid", [1000], 25.0, state_noise={"alpha": 1e-3, "q": 1e-2},
                        adequacy=False)
    assert not off.adequacy and any(w.startswith("mean NIS") for w in off.warnings)


def test_step_derivatives_match_scipy_frechet(record):
    """The re-anchored discretization's parameter derivatives (the Taylor polynomial
    differentiated in the parameters' row directions) against scipy's expm_frechet of
    h [[A, B], [0, 0]] in the directions h [[dA_k, dB_k], [0, 0]]."""
    import scipy.linalg

    from aeframe.estimation.augmented import AugmentedModel

    ac, data = record
    model = _start(ac)[0]
    sys = AugmentedModel(model, [0, 1], "zoh-mid", data.dt, 0, "expm", 1e-3)
    assert sys._rank1 is not None                  # the rigid derivatives enter single rows
    th = sys.theta0 * 1.02
    dPhi, dGam = sys.step_derivatives(th)
    A, B, _, _ = sys.matrices(th)
    dA, dB, _, _ = sys.derivatives(th)
    ns, nu, h = sys.ns, sys.nu, 0.5 * data.dt
    M = np.zeros((ns + nu, ns + nu))
    M[:ns, :ns], M[:ns, ns:] = A * h, B * h
    for kk in range(sys.k):
        Ek = np.zeros_like(M)
        Ek[:ns, :ns], Ek[:ns, ns:] = dA[kk] * h, dB[kk] * h
        ref = scipy.linalg.expm_frechet(M, Ek, compute_expm=False)[:ns]
        got = np.concatenate((dPhi[kk], dGam[kk]), axis=1)
        assert np.max(np.abs(got - ref)) < 1e-11 * np.max(np.abs(ref))


def test_smoother_without_process_noise_says_why_it_gives_no_histories(record):
    """No process noise on any augmented state (the default): the RTS recursion would run the
    dynamics backward (gain F^-1) and return round-off (1e24 states, or a singular predicted
    covariance from filterpy's inv): a named warning, no smoothed histories, the estimates those
    of the filter without the smoother."""
    ac, data = record
    model = _start(ac)[0]
    with pytest.warns(aeframe.EstimationWarning, match="no smoothed histories.*process noise"):
        r = aeframe.get_estimator("ekf", smoother=True).fit(model, data)
    assert "smoothed_state_history" not in r.info
    assert r.info["smoother"].startswith("not computed")
    plain = _fit("ekf", _start(ac)[0], data)
    np.testing.assert_allclose(r.theta, plain.theta, rtol=1e-12)
