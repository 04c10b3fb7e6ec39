"""Frequency-domain maximum likelihood: exact recovery, Cramér-Rao bounds by Monte Carlo, bounds,
warnings instead of crashes, and named errors for bad settings or data."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg

import aeframe
from aeframe.core.errors import DataError, EstimationWarning, InputError


def simulate(aircraft, **options):
    return aeframe.get_datasource("simulated-frequency", aircraft=aircraft, **options).load()


def fit_quietly(model, data, **settings):
    """Fit and return (result, warning messages)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = aeframe.get_estimator("fd-mle", **settings).fit(model, data)
    return res, [str(w.message) for w in caught if issubclass(w.category, EstimationWarning)]


def perturbed_start(aircraft, factor=1.15, names=aeframe.RIGID_DERIVATIVES):
    return {k: aircraft.derivatives[k] * factor for k in names}


# ---------------------------------------------------------------------------------------------
# noise-free recovery
# ---------------------------------------------------------------------------------------------
def test_case1_recovers_true_derivatives_from_noise_free_data(c2):
    """The note's case 1: full model on full-model data (default simulated grid) from a 15% off
    start recovers the six true derivatives to 1e-6 relative."""
    data = simulate(c2)
    model = aeframe.get_model("full", c2, values=perturbed_start(c2))
    res, warns = fit_quietly(model, data)
    assert res.converged, res.message
    assert not warns
    assert set(res.estimates) == set(aeframe.RIGID_DERIVATIVES) == set(res.std)
    for k, v in res.estimates.items():
        assert v == pytest.approx(c2.derivatives[k], rel=1e-6), k
    # the fitted response is the data
    np.testing.assert_allclose(res.predicted.response, data.response, rtol=1e-6,
                               atol=1e-9 * np.abs(data.response).max())
    assert res.residuals.shape == data.response.shape
    assert model.theta0 == pytest.approx([c2.derivatives[k] * 1.15 for k in aeframe.RIGID_DERIVATIVES])


def test_modal_parameters_can_be_estimated(tiny):
    """A freed in-vacuo frequency and modal coefficient are recovered like the derivatives."""
    data = simulate(tiny)
    free = ["Cz_alpha", "Cm_q", "omega_1", "Ceta_1_alpha"]
    model = aeframe.get_model("full", tiny, free=free,
                              values={"omega_1": 16.0, "Ceta_1_alpha": -0.5, "Cz_alpha": -4.0})
    res, warns = fit_quietly(model, data)
    assert res.converged and not warns
    truth = {"Cz_alpha": -4.5, "Cm_q": -15.0, "omega_1": 15.0, "Ceta_1_alpha": -0.6}
    for k in free:
        assert res.estimates[k] == pytest.approx(truth[k], rel=1e-6), k


def test_single_output_data_is_fitted_on_that_output(c2):
    data = simulate(c2).select_outputs(["a_z"])
    res, _ = fit_quietly(aeframe.get_model("full", c2, values=perturbed_start(c2, 1.05)), data)
    assert res.predicted.output_names == ["a_z"]
    for k, v in res.estimates.items():
        assert v == pytest.approx(c2.derivatives[k], rel=1e-5), k


# ---------------------------------------------------------------------------------------------
# Cramér-Rao bounds
# ---------------------------------------------------------------------------------------------
def test_known_noise_crb_is_the_inverse_fisher_information(tiny):
    """noise='known': the covariance is (2 Re sum S^H R^-1 S)^-1 computed here from the model's
    sensitivities and the data's stated noise."""
    data = simulate(tiny, noise_std={"alpha": 1e-3, "q": 2e-3, "a_z": 5e-3}, seed=1)
    model = aeframe.get_model("full", tiny)
    res, _ = fit_quietly(model, data, noise="known")
    _, S = model.sensitivities(data.omega, res.theta)
    W = 1.0 / data.noise_std**2
    fisher = 2.0 * np.real(np.einsum("fyuk,fyu,fyul->kl", S.conj(), W, S))
    np.testing.assert_allclose(res.covariance, np.linalg.inv(fisher), rtol=1e-6)
    corr = res.correlation
    np.testing.assert_allclose(np.diag(corr), 1.0, rtol=1e-12)
    np.testing.assert_allclose(corr, corr.T, rtol=1e-12)


@pytest.mark.slow
def test_monte_carlo_spread_matches_cramer_rao_bound(c2):
    """300 seeded replicates of noisy case-1 data: the sample std of every estimate is within 20%
    of the mean CRB std, the sample mean within 3 standard errors of the truth, and the estimated
    residual variance matches the simulated noise level (E|n|^2 = std^2)."""
    n_rep = 300
    model = aeframe.get_model("full", c2)          # one instance reused: its caches stay warm
    est = aeframe.get_estimator("fd-mle")
    truth = model.theta0.copy()
    theta, crb, r_ratio = [], [], []
    for i in range(n_rep):
        data = simulate(c2, noise_relative=0.05, seed=i)
        res = est.fit(model, data)
        theta.append(res.theta)
        crb.append(np.sqrt(np.diag(res.covariance)))
        r_ratio.append(np.array(res.info["noise_variance"]) / np.array(data.metadata["noise_std"]) ** 2)
    np.testing.assert_array_equal(model.theta0, truth)        # fit() does not move the model
    theta, crb = np.array(theta), np.array(crb)
    sample_std = theta.std(axis=0, ddof=1)
    ratio = sample_std / crb.mean(axis=0)
    z = (theta.mean(axis=0) - truth) / (sample_std / np.sqrt(n_rep))
    names = model.free_names
    assert np.all(np.abs(ratio - 1) < 0.2), dict(zip(names, ratio, strict=True))
    assert np.all(np.abs(z) < 3), dict(zip(names, z, strict=True))
    # ML variance estimate: E R = std^2 (1 - p/N_points), p/N tiny here
    np.testing.assert_allclose(np.mean(r_ratio, axis=0), 1.0, atol=0.03)


# ---------------------------------------------------------------------------------------------
# bounds and warnings
# ---------------------------------------------------------------------------------------------
def test_bound_that_excludes_the_truth_is_respected_and_warned(c2):
    # truth Cm_alpha = c2's value; the bounds exclude it
    true = c2.derivatives["Cm_alpha"]
    lo, hi = true * 0.9, true * 0.5            # negative value: [0.9 t, 0.5 t] excludes t
    model = aeframe.get_model("full", c2, bounds={"Cm_alpha": (lo, hi)},
                              values={"Cm_alpha": true * 0.7})
    res, warns = fit_quietly(model, simulate(c2, noise_relative=0.01, seed=3))
    assert lo <= res.estimates["Cm_alpha"] <= hi
    assert res.estimates["Cm_alpha"] == pytest.approx(lo, rel=1e-12)
    assert any("Cm_alpha" in w and "bound" in w for w in warns), warns


def test_bound_that_contains_the_truth_does_not_bias(c2):
    true = c2.derivatives["Cz_q"]
    model = aeframe.get_model("full", c2, bounds={"Cz_q": (true * 1.01, true * 0.8)},
                              values={"Cz_q": true * 0.9})
    res, warns = fit_quietly(model, simulate(c2))
    assert res.estimates["Cz_q"] == pytest.approx(true, rel=1e-6)
    assert not warns


def test_unidentifiable_mode_scaling_warns_instead_of_crashing(tiny1_spec, to_toml):
    """A mode's amplitude is arbitrary: scaling eta by s multiplies its force and moment
    coefficients by s and its generalized forces by 1/s. With no eta-dot terms, freeing both sets
    leaves an exactly flat direction - the Fisher information is singular."""
    md = tiny1_spec["modes"][0]
    md["Cz_etadot"] = md["Cm_etadot"] = 0.0
    ac = aeframe.parse_aircraft(to_toml(tiny1_spec))
    free = ["Cz_eta_1", "Cm_eta_1", "Ceta_1_alpha", "Ceta_1_q", "Ceta_1_delta"]
    model = aeframe.get_model("full", ac, free=free)
    res, warns = fit_quietly(model, simulate(ac, noise_relative=0.01, seed=0))
    assert any("singular" in w for w in warns), warns
    assert np.all(np.isfinite(res.theta))
    # issue 20: one parameter of the flat scaling direction is reported unidentifiable (std inf,
    # the combination named, flagged); the others keep finite bounds (of the fit with it fixed)
    bad = res.unidentifiable
    assert len(bad) == 1 and res.std[bad[0]] == np.inf and res.flagged
    assert all(np.isfinite(res.std[n]) for n in free if n not in bad)
    combo = res.info["identifiability"]["unidentifiable"][0]["combination"]
    assert sum(n in combo for n in free) >= 2, combo
    # the flat direction is the scaling: the products the data see are still right
    e = res.estimates
    assert e["Cz_eta_1"] * e["Ceta_1_alpha"] == pytest.approx(md["Cz_eta"] * md["C_alpha"], rel=0.05)


def test_too_few_data_points_warn_instead_of_crashing(c2):
    """Six derivatives from one output at two frequencies (four real numbers)."""
    data = simulate(c2, model="rigid", omega=[1.0, 2.0]).select_outputs(["alpha"])
    res, warns = fit_quietly(aeframe.get_model("rigid", c2), data)
    assert any("singular" in w for w in warns), warns
    assert np.all(np.isfinite(res.theta))


def test_strong_correlation_is_warned(tiny1):
    """omega_1 and the diagonal aerodynamic stiffness C^eta1_eta1 both enter through
    -omega^2 + k C^eta1_eta1; only the small structural damping tells them apart."""
    model = aeframe.get_model("full", tiny1, free=["omega_1", "Ceta_1_eta_1"])
    res, warns = fit_quietly(model, simulate(tiny1, noise_relative=0.01, seed=0))
    assert abs(res.correlation[0, 1]) > 0.98
    assert any("omega_1" in w and "Ceta_1_eta_1" in w and "correlated" in w for w in warns), warns


def test_non_convergence_is_warned(c2):
    model = aeframe.get_model("full", c2, values=perturbed_start(c2, 1.3))
    res, warns = fit_quietly(model, simulate(c2, noise_relative=0.02, seed=0), max_iter=1)
    assert not res.converged
    assert any("did not converge" in w for w in warns), warns


def test_no_free_parameters(c2):
    model = aeframe.get_model("rigid", c2, free=[])
    res, _ = fit_quietly(model, simulate(c2))
    assert res.estimates == {} and res.covariance.shape == (0, 0)


# ---------------------------------------------------------------------------------------------
# bad settings and data
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("settings,field", [({"noise": "guess"}, "fd-mle.noise"),
                                            ({"max_iter": 0}, "fd-mle.max_iter"),
                                            ({"max_iter": 2.5}, "fd-mle.max_iter")])
def test_bad_settings_are_named(settings, field, c2):
    with pytest.raises(InputError, match=field.replace(".", r"\.")):
        aeframe.get_estimator("fd-mle", **settings).fit(aeframe.get_model("rigid", c2),
                                                        simulate(c2, n_freq=10))


def test_known_noise_needs_noise_std(c2):
    with pytest.raises(InputError, match="noise_std"):
        aeframe.get_estimator("fd-mle", noise="known").fit(aeframe.get_model("rigid", c2),
                                                           simulate(c2, n_freq=10))


def test_unknown_estimator_setting_names_valid_ones():
    with pytest.raises(InputError, match="max_iter"):
        aeframe.get_estimator("fd-mle", maxiter=3)


def test_data_the_model_cannot_fit_are_named_errors(c2):
    data = simulate(c2, n_freq=10)
    model = aeframe.get_model("rigid", c2)
    other = aeframe.FrequencyResponseData(data.omega, data.response, ["x", "y", "z"], ["delta"])
    with pytest.raises(DataError, match="output_names"):
        aeframe.get_estimator("fd-mle").fit(model, other)
    other = aeframe.FrequencyResponseData(data.omega, data.response, data.output_names, ["elevator"])
    with pytest.raises(DataError, match="input_names"):
        aeframe.get_estimator("fd-mle").fit(model, other)
    with pytest.raises(DataError, match="frequency-response"):
        aeframe.get_estimator("fd-mle").fit(model, np.zeros(3))


# ---------------------------------------------------------------------------------------------
# delayed feed-through as the samples of a held record see it
# ---------------------------------------------------------------------------------------------
def _delayed_record(tau, rate=50):
    inp = [{"kind": "3211", "amplitude": 0.02, "unit_time": 0.4, "delay": 1.0, "rest": 4.0},
           {"kind": "multisine", "amplitude": 0.02, "omega_min": 0.5, "omega_max": 30.0,
            "duration": 20.0, "rest": 8.0}]
    return aeframe.get_datasource("simulated-time", aircraft="c2", model="rigid",
                                  model_options={"delays": True}, values={"delay_delta": tau},
                                  sample_rate=rate, input=inp).load()


@pytest.mark.parametrize("tau, rate", [(0.043, 50), (0.043, 25), (0.017, 100)])
def test_delayed_feedthrough_matches_the_transform_of_the_record(tau, rate):
    """A noise-free record with a fractional input delay: the sampled response is the exact
    sampled-data transfer function over the hold's factor (here transcribed with plain scipy:
    the delay split into whole samples k and a fraction f by hand, one expm per piece), and the
    record's transform minus it is exactly the discrete transient dt C (zI - Phi)^-1 z dx (least
    squares in dx: 1e-12 left). The plain e^{-j w tau} response is off by the feed-through's
    timing error (up to half a sample, a few per cent) and the aliasing."""
    data = _delayed_record(tau, rate)
    fd = data.to_frequency_data()
    model = aeframe.get_model("rigid", "c2", delays=True, values={"delay_delta": tau})
    meas = fd.response[:, :, 0]
    ss = model.statespace()
    A, B, C, D = (np.asarray(getattr(ss, m), dtype=float) for m in "ABCD")
    n, w, dt = A.shape[0], fd.omega, 1.0 / rate

    def expm_pair(h):
        M = np.zeros((n + 1, n + 1))
        M[:n, :n], M[:n, n:] = A * h, B * h
        E = scipy.linalg.expm(M)
        return E[:n, :n], E[:n, n:]

    # total delay tau - dt/2 (the mid-interval hold) = (k + f) dt
    k = int(np.floor((tau - dt / 2) / dt))
    f = (tau - dt / 2) / dt - k
    Phi, Gam = expm_pair(dt)
    _, G0 = expm_pair((1 - f) * dt)
    G1 = Gam - G0
    z = np.exp(1j * w * dt)
    Hd = np.array([C @ np.linalg.solve(zi * np.eye(n) - Phi, G0 * zi**-k + G1 * zi**(-k - 1))
                   + D * zi ** (-k - (f > 0)) for zi in z])[:, :, 0]
    ref = Hd / np.sinc(w * dt / (2 * np.pi))[:, None]
    got = model.frequency_response(w, sample_time=dt)[:, :, 0]
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
    # what is left in the record is the discrete transient, to rounding
    G = np.array([dt * C @ np.linalg.inv(zi * np.eye(n) - Phi) * zi for zi in z]) \
        / fd.metadata["input_transform"][:, None, None]
    r = meas - got
    M = np.concatenate([G.reshape(-1, n).real, G.reshape(-1, n).imag])
    dx = np.linalg.lstsq(M, np.concatenate([r.ravel().real, r.ravel().imag]), rcond=None)[0]
    assert np.max(np.abs(r - G @ dx) / np.abs(got)) < 1e-9
    iz = fd.output_names.index("a_z")
    err_plain = np.max(np.abs(meas[:, iz] - model.frequency_response(w)[:, iz, 0] - (G @ dx)[:, iz])
                       / np.abs(got[:, iz]))
    assert err_plain > 1e-3, err_plain


def test_delayed_feedthrough_sensitivities_are_exact():
    model = aeframe.get_model("rigid", "c2", delays=True, values={"delay_delta": 0.043})
    w = np.linspace(0.5, 20.0, 15)
    th = model.theta0
    H, dH = model.sensitivities(w, th, sample_time=0.02)
    np.testing.assert_allclose(H, model.frequency_response(w, th, sample_time=0.02), rtol=1e-12)
    for k in range(th.size):
        h = 1e-6 * max(abs(th[k]), 1.0)
        e = np.zeros_like(th)
        e[k] = h
        fdiff = (model.frequency_response(w, th + e, sample_time=0.02)
                 - model.frequency_response(w, th - e, sample_time=0.02)) / (2 * h)
        np.testing.assert_allclose(dH[..., k], fdiff, rtol=1e-5, atol=1e-9 * np.abs(H).max())


def test_fdmle_recovers_a_fractional_delay_and_cz_q_noise_free():
    """The free-delay bias of issue 9 (Cz_q -0.10 noise-free at 25, 50 and 100 Hz alike: the
    feed-through's 0.003 s timing error, the same fraction tau - dt round(tau/dt) at all three
    rates) is gone."""
    data = _delayed_record(0.043)
    res = aeframe.get_estimator("fd-mle").fit(aeframe.get_model("rigid", "c2", delays=True), data)
    truth = aeframe.get_model("rigid", "c2", delays=True, values={"delay_delta": 0.043})
    assert res.estimates["delay_delta"] == pytest.approx(0.043, abs=2e-4)
    assert res.estimates["Cz_q"] == pytest.approx(truth.parameters["Cz_q"].value, abs=0.01)


def test_modal_parameter_and_delay_sensitivities_are_exact():
    """A non-affine model (a modal frequency free) with an input delay: the sensitivities carry
    the delay as the response does (the varying-row route used to return them undelayed)."""
    model = aeframe.get_model("full", "c2", delays=True, free=["Cz_alpha", "omega_1",
                                                                "delay_delta"],
                              values={"delay_delta": 0.033})   # 1.65 samples: off a step of tau_s
    w = np.linspace(0.5, 40.0, 25)
    th = model.theta0
    for opts in ({}, {"sample_time": 0.02}):
        H, dH = model.sensitivities(w, th, **opts)
        np.testing.assert_allclose(H, model.frequency_response(w, th, **opts), rtol=1e-10)
        for k in range(th.size):
            h = 1e-6 * max(abs(th[k]), 1.0)
            e = np.zeros_like(th)
            e[k] = h
            fdiff = (model.frequency_response(w, th + e, **opts)
                     - model.frequency_response(w, th - e, **opts)) / (2 * h)
            np.testing.assert_allclose(dH[..., k], fdiff, rtol=1e-5,
                                       atol=1e-8 * np.abs(H).max())
