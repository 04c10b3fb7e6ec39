"""Likelihood, InferenceData (mcmc and Laplace), netCDF round trips, diagnostics and PSIS-LOO."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy import integrate, stats

import aeframe
from aeframe import inference
from aeframe.core.errors import DataError, EstimationWarning, InputError, ParameterError
from aeframe.core.model import Model
from aeframe.core.parameters import Parameter, ParameterSet
from aeframe.core.priors import Normal
from aeframe.inference import diagnostics
from aeframe.inference.likelihood import (
    FrequencyLikelihood,
    complex_gaussian_loglik,
    marginal_loglik,
    pointwise_loglik,
)
from aeframe.lti.statespace import StateSpace

POLES = (1.0, 5.0)


class LinearToy(Model):
    """H = [a G1 + b G2, b G1], G_i = 1/(s + p_i)."""

    name = "linear-toy"

    def __init__(self):
        self.parameters = ParameterSet([Parameter("a", 1.0, free=True, prior=Normal(1, 1)),
                                        Parameter("b", -0.5, free=True, prior=Normal(0, 1))])

    def assemble(self, v):
        a, b = v["a"], v["b"]
        return StateSpace(np.diag([-POLES[0], -POLES[1]]), np.ones((2, 1)),
                          np.array([[a, b], [b, 0.0 * a]]), np.zeros((2, 1)), ["x1", "x2"],
                          ["u"], ["y1", "y2"], ["", ""], [""])


def toy_response(w, a, b):
    g1, g2 = 1 / (1j * w + POLES[0]), 1 / (1j * w + POLES[1])
    return np.stack([a * g1 + b * g2, b * g1], axis=-1)[..., None]


def toy_data(seed=0, n=12, std=(0.05, 0.08)):
    w = np.logspace(-1, 1.3, n)
    rng = np.random.default_rng(seed)
    s = np.asarray(std)[None, :, None]
    z = toy_response(w, 1.0, -0.5) + s * (rng.standard_normal((n, 2, 1))
                                           + 1j * rng.standard_normal((n, 2, 1))) / np.sqrt(2)
    return aeframe.FrequencyResponseData(w, z, ["y1", "y2"], ["u"],
                                         noise_std=np.broadcast_to(s, (n, 2, 1)),
                                         metadata={"source": "toy",
                                                   "true_values": {"a": 1.0, "b": -0.5}})


@pytest.fixture(scope="module")
def toy_mcmc():
    data = toy_data()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)
        res = aeframe.get_estimator("mcmc", nwalkers=8, max_steps=120, n_tau=1e6, seed=4,
                                    max_draws=400).fit(LinearToy(), data)
    return res, data


# -- the likelihood ------------------------------------------------------------------------------
def test_complex_gaussian_loglik_is_the_bivariate_normal_of_re_and_im():
    rng = np.random.default_rng(1)
    e = rng.standard_normal((2, 7, 3, 1)) + 1j * rng.standard_normal((2, 7, 3, 1))
    var = np.array([0.3, 1.2, 2.0])[None, :, None]
    ref = (stats.norm.logpdf(e.real, scale=np.sqrt(var / 2))
           + stats.norm.logpdf(e.imag, scale=np.sqrt(var / 2)))
    np.testing.assert_allclose(pointwise_loglik(e, var), ref, rtol=1e-12)
    np.testing.assert_allclose(complex_gaussian_loglik(e, var), ref.sum(axis=(1, 2, 3)), rtol=1e-12)
    np.testing.assert_allclose(complex_gaussian_loglik(e, var, per_output=True),
                               ref.sum(axis=(1, 3)), rtol=1e-12)


@pytest.mark.parametrize("with_profile", [False, True])
def test_marginal_loglik_is_the_jeffreys_integral_over_the_noise_variance(with_profile):
    rng = np.random.default_rng(2)
    e = (rng.standard_normal((6, 2, 1)) + 1j * rng.standard_normal((6, 2, 1))) * 0.3
    prof = np.exp(rng.normal(0, 0.5, (6, 2, 1))) if with_profile else None
    got = marginal_loglik(e, prof, per_output=True)
    for j in range(2):
        p = np.ones(6) if prof is None else prof[:, j, 0]
        a2 = np.abs(e[:, j, 0]) ** 2

        def ll(r, a2=a2, p=p):
            return float(np.sum(-a2 / (r * p) - np.log(np.pi * r * p)))
        r_hat = np.mean(a2 / p)
        peak = ll(r_hat)
        # integrate exp(ll(R) - peak) / R dR over log R (Jeffreys prior), then add the peak back
        val, _ = integrate.quad(lambda t, pk=peak: math.exp(ll(math.exp(t)) - pk), math.log(r_hat) - 8,
                                math.log(r_hat) + 8, limit=200)
        assert got[j] == pytest.approx(peak + math.log(val), rel=1e-8)


@pytest.mark.parametrize("profile", [False, True])
def test_frequency_likelihood_fast_path_equals_the_reference_functions(profile):
    data = toy_data(seed=8, n=10)
    std = data.noise_std * (np.linspace(1, 3, 10)[:, None, None] if profile else 1.0)
    meta = {"noise_profile": True} if profile else {}
    d = aeframe.FrequencyResponseData(data.omega, data.response, data.output_names,
                                      data.input_names, noise_std=std, metadata=meta)
    th = np.array([[1.1, -0.4], [0.9, -0.6], [1.0, -0.5]])
    e = np.stack([d.response - toy_response(d.omega, a, b) for a, b in th])
    p = std**2 / np.mean(std**2, axis=(0, 2), keepdims=True) if profile else None
    known = FrequencyLikelihood(LinearToy(), d, noise="known")
    np.testing.assert_allclose(known(th, per_output=True),
                               complex_gaussian_loglik(e, std**2, per_output=True), rtol=1e-9, atol=1e-7)
    marg = FrequencyLikelihood(LinearToy(), d, noise="marginal")
    np.testing.assert_allclose(marg(th), marginal_loglik(e, p), rtol=1e-9, atol=1e-7)
    samp = FrequencyLikelihood(LinearToy(), d, noise="sampled")
    ls = np.log([[0.05, 0.1], [0.07, 0.2], [0.04, 0.09]])
    var = np.exp(2 * ls)[:, None, :, None] * (1.0 if p is None else p)
    np.testing.assert_allclose(samp(th, ls), complex_gaussian_loglik(e, var), rtol=1e-9, atol=1e-7)


@pytest.mark.parametrize("noise", ["known", "marginal", "sampled"])
def test_likelihood_of_an_affine_model_equals_the_reference_functions_with_control(noise):
    """The full model takes the engine's residual plan; python-control gives the responses."""
    control = pytest.importorskip("control")
    data = aeframe.get_datasource("simulated-frequency", aircraft="c2", noise_relative=0.05,
                                  seed=4, n_freq=40).load().select_outputs(["a_z", "alpha"])
    model = aeframe.get_model("full", "c2")
    like = FrequencyLikelihood(model, data, noise)
    th = model.theta0 * (1 + 0.05 * np.random.default_rng(0).standard_normal((3, model.theta0.size)))
    w = data.omega
    H = np.stack([np.moveaxis(np.asarray(control.ss(*(getattr(model.statespace(t), m) for m in "ABCD"))(
        1j * w)).reshape(3, 1, w.size), -1, 0) for t in th])[:, :, [2, 0]]
    e = data.response - H
    ls = np.log([[0.05, 0.1], [0.07, 0.2], [0.04, 0.09]]) if noise == "sampled" else None
    if noise == "known":
        ref = complex_gaussian_loglik(e, data.noise_std**2, per_output=True)
    elif noise == "marginal":
        ref = marginal_loglik(e, per_output=True)
    else:
        ref = complex_gaussian_loglik(e, np.exp(2 * ls)[:, None, :, None], per_output=True)
    np.testing.assert_allclose(like(th, ls, per_output=True), ref, rtol=1e-9)
    assert like._plan is not None and like._plan[1] is not None      # the fast route was taken
    np.testing.assert_allclose(like(th[0], None if ls is None else ls[0]), ref[0].sum(), rtol=1e-9)


def test_conditional_noise_draws_are_inverse_gamma():
    data = toy_data(seed=3, n=40)
    data.noise_std = None
    like = FrequencyLikelihood(LinearToy(), data)
    assert like.noise == "marginal"
    e = like.residuals(np.array([[1.0, -0.5]]))
    S = np.sum(np.abs(e) ** 2, axis=(1, 3))[0]
    draws = np.array([like.draw_variance(e, np.random.default_rng(i))[0, 0, :, 0]
                      for i in range(4000)])
    n = like.n_points
    mean_ref = S / (n - 1)                       # mean of InvGamma(n, S)
    sd_ref = mean_ref / math.sqrt(n - 2)
    assert np.all(np.abs(draws.mean(axis=0) - mean_ref) < 4 * sd_ref / math.sqrt(4000))
    assert np.all(np.abs(draws.std(axis=0) / sd_ref - 1) < 0.08)


def test_fdmle_log_likelihood_is_the_shared_one_and_its_optimum_the_flat_prior_mode():
    data = aeframe.get_datasource("simulated-frequency", aircraft="c2", noise_relative=0.05,
                                  seed=5, n_freq=60).load()
    model = aeframe.get_model("rigid", "c2")
    fd = aeframe.get_estimator("fd-mle", noise="estimate").fit(model, data)
    r = np.asarray(fd.info["noise_variance"])[None, :, None]
    known = FrequencyLikelihood(model, data, variance=r)
    assert float(known(fd.theta)[0]) == pytest.approx(fd.log_likelihood, rel=1e-12)
    # relaxation estimate = maximizer of the Jeffreys-marginal likelihood: zero gradient there
    no_std = aeframe.FrequencyResponseData(data.omega, data.response, data.output_names,
                                           data.input_names)
    marg = FrequencyLikelihood(model, no_std)
    sd = np.sqrt(np.diag(fd.covariance))
    for k in range(sd.size):
        h = np.zeros(sd.size)
        h[k] = 1e-3 * sd[k]
        g = (marg(fd.theta + h)[0] - marg(fd.theta - h)[0]) / 2   # change per 1e-3 std
        assert abs(g) < 1e-5, model.free_names[k]


def test_likelihood_rejects_bad_noise_settings():
    data = toy_data()
    with pytest.raises(InputError, match="unknown noise mode"):
        FrequencyLikelihood(LinearToy(), data, noise="white")
    rel = aeframe.FrequencyResponseData(data.omega, data.response, data.output_names,
                                        data.input_names, noise_std=data.noise_std,
                                        metadata={"noise_std_relative": True})
    with pytest.raises(InputError, match="only relative"):
        FrequencyLikelihood(LinearToy(), rel, noise="known")
    like = FrequencyLikelihood(LinearToy(), rel)
    assert like.noise == "marginal" and like.profile is not None
    bad = aeframe.FrequencyResponseData(data.omega, data.response, ["y1", "zz"], data.input_names)
    with pytest.raises(DataError, match="not outputs of the model"):
        FrequencyLikelihood(LinearToy(), bad)


# -- InferenceData from mcmc ---------------------------------------------------------------------
def test_mcmc_inference_data_groups_and_values(toy_mcmc):
    res, data = toy_mcmc
    idata = res.to_inference_data()
    assert {"posterior", "sample_stats", "log_likelihood", "posterior_predictive",
            "observed_data", "constant_data"} <= set(inference.groups(idata))
    d = inference.posterior_draws(idata)
    assert set(d) == {"a", "b"} and d["a"].shape[0] == 8          # chain = walker
    ll = inference.pointwise_log_likelihood(idata)
    assert ll.shape == d["a"].shape + (12, 2, 1)
    # the pointwise log-likelihood at one draw from the closed-form toy response
    c, k = 3, 5
    z = data.response
    var = data.noise_std ** 2
    ref = -np.abs(z - toy_response(data.omega, d["a"][c, k], d["b"][c, k])) ** 2 / var \
        - np.log(np.pi * var)
    np.testing.assert_allclose(ll[c, k], ref, rtol=1e-9)
    # lp = log prior + log likelihood
    ss = inference.posterior_draws(idata, group="sample_stats")
    lp_ref = (stats.norm.logpdf(d["a"], 1, 1) + stats.norm.logpdf(d["b"], 0, 1)
              + ll.sum(axis=(2, 3, 4)))
    np.testing.assert_allclose(ss["lp"], lp_ref, rtol=1e-9)
    assert np.all((ss["acceptance_rate"] >= 0) & (ss["acceptance_rate"] <= 1))
    model_resp = inference.predictive(idata, "model")
    np.testing.assert_allclose(model_resp[c, k], toy_response(data.omega, d["a"][c, k],
                                                              d["b"][c, k]), rtol=1e-5)
    rep = inference.predictive(idata, "replicate")
    # replicate noise has the data's noise std (E|n|^2 = std^2)
    n2 = np.mean(np.abs(rep - model_resp) ** 2, axis=(0, 1, 2, 4))
    np.testing.assert_allclose(n2, np.array([0.05, 0.08]) ** 2, rtol=0.1)
    obs = inference.observed_data(idata)
    np.testing.assert_array_equal(obs.response, data.response)
    at = inference.get_attrs(idata)
    assert at["model"] == "linear-toy" and at["estimator"] == "mcmc"
    assert at["posterior_kind"] == "mcmc" and at["noise_mode"] == "known"
    assert at["settings"]["nwalkers"] == 8 and at["aeframe_version"] == aeframe.__version__
    assert at["true_values"] == {"a": 1.0, "b": -0.5}
    assert at["stopped_by"] == "step cap"


def test_inference_data_round_trips_through_netcdf(toy_mcmc, tmp_path):
    res, _ = toy_mcmc
    path = inference.save_netcdf(res, tmp_path / "toy.nc")
    back = inference.load_netcdf(path)
    assert set(inference.groups(back)) == set(inference.groups(res.idata))
    for g in ("posterior", "sample_stats"):
        a, b = inference.posterior_draws(res.idata, group=g), inference.posterior_draws(back, group=g)
        for n in a:
            np.testing.assert_array_equal(a[n], b[n])
    np.testing.assert_array_equal(inference.pointwise_log_likelihood(back),
                                  inference.pointwise_log_likelihood(res.idata))
    np.testing.assert_array_equal(inference.predictive(back), inference.predictive(res.idata))
    assert inference.get_attrs(back) == inference.get_attrs(res.idata)
    np.testing.assert_array_equal(inference.observed_data(back).noise_std,
                                  inference.observed_data(res.idata).noise_std)
    with pytest.raises(DataError, match="not found"):
        inference.load_netcdf(tmp_path / "missing.nc")
    junk = tmp_path / "junk.nc"
    junk.write_text("not netcdf")
    with pytest.raises(DataError, match="not a readable"):
        inference.load_netcdf(junk)


# -- Laplace conversion of point estimators ------------------------------------------------------
def test_fdmle_gaussian_approximation_and_its_groups():
    data = toy_data(seed=7, n=30)
    model = LinearToy()
    fd = aeframe.get_estimator("fd-mle", noise="known").fit(model, data)
    idata = fd.to_inference_data(model=model, data=data, n_chains=4, n_draws=2000, seed=1)
    at = inference.get_attrs(idata)
    assert at["posterior_kind"] == "laplace" and "Laplace" in at["approximation"]
    d = inference.posterior_draws(idata)
    X = np.column_stack([d["a"].ravel(), d["b"].ravel()])
    n = X.shape[0]
    sd = np.sqrt(np.diag(fd.covariance))
    assert np.all(np.abs(X.mean(0) - fd.theta) < 4 * sd / math.sqrt(n))
    np.testing.assert_allclose(np.cov(X, rowvar=False), fd.covariance, rtol=0.08,
                               atol=0.08 * sd.prod())
    assert inference.pointwise_log_likelihood(idata).shape == (4, 2000, 30, 2, 1)
    assert np.isfinite(inference.loo(idata).elpd)       # PSIS-LOO runs on it
    # without model/data: posterior and the data reconstructed from predicted + residuals
    bare = fd.to_inference_data()
    assert not inference.has_group(bare, "log_likelihood")
    np.testing.assert_allclose(inference.observed_data(bare).response, data.response, rtol=1e-12)
    # failures are named
    fd_bad = aeframe.get_estimator("fd-mle", noise="known").fit(model, data)
    fd_bad.covariance = np.full((2, 2), np.nan)
    with pytest.raises(ParameterError, match="no finite covariance"):
        fd_bad.to_inference_data()
    other = LinearToy().fix(["b"])
    with pytest.raises(ParameterError, match="differ"):
        fd.to_inference_data(model=other, data=data)


# -- diagnostics ------------------------------------------------------------------------------
def _idata_from(x):
    return inference.build_inference_data({"p": x}, attrs={"posterior_kind": "mcmc",
                                                          "parameter_names": ["p"]})


def _ar1(rho, shape, seed):
    rng = np.random.default_rng(seed)
    x = np.empty(shape)
    x[..., 0] = rng.standard_normal(shape[:-1])
    eps = rng.standard_normal(shape) * math.sqrt(1 - rho**2)
    for t in range(1, shape[-1]):
        x[..., t] = rho * x[..., t - 1] + eps[..., t]
    return x


def test_rhat_ess_and_autocorrelation_against_known_processes():
    iid = np.random.default_rng(0).standard_normal((4, 2000))
    rep = diagnostics.convergence_report(_idata_from(iid))
    assert rep.ok and rep.table["p"]["r_hat"] < 1.005
    assert abs(rep.table["p"]["ess_bulk"] / 8000 - 1) < 0.15
    rho = 0.8
    x = _ar1(rho, (8, 4000), 1)
    ess_ref = x.size * (1 - rho) / (1 + rho)             # AR(1): tau = (1 + rho) / (1 - rho)
    assert abs(inference.ess(_idata_from(x))["p"] / ess_ref - 1) < 0.2
    tau = diagnostics.autocorrelation_time(np.transpose(x)[:, :, None])
    assert abs(tau[0] / ((1 + rho) / (1 - rho)) - 1) < 0.15
    assert abs(inference.mcse(_idata_from(x))["p"] / math.sqrt(1 / ess_ref) - 1) < 0.2


def test_unmixed_chains_and_too_few_samples_warn():
    rng = np.random.default_rng(2)
    x = rng.standard_normal((4, 500)) + np.array([0, 0, 0, 1.0])[:, None]
    with pytest.warns(EstimationWarning) as rec:
        issues = diagnostics.check_convergence(_idata_from(x))
    assert any("R-hat" in i for i in issues) and any("R-hat" in str(w.message) for w in rec)
    with pytest.warns(EstimationWarning) as rec:
        issues = diagnostics.check_convergence(_idata_from(_ar1(0.95, (4, 300), 3)))
    assert any("bulk ESS" in str(w.message) for w in rec)
    assert [str(w.message) for w in rec] == issues
    laplace = inference.build_inference_data({"p": rng.standard_normal((1, 50))},
                                             attrs={"posterior_kind": "laplace"})
    assert diagnostics.convergence_report(laplace).ok        # independent draws: never flagged


def test_acceptance_from_the_chain():
    chain = np.zeros((5, 2, 1))
    chain[:, 0, 0] = [0, 1, 1, 2, 3]            # walker 0 moved 3 of 4 times
    chain[:, 1, 0] = [0, 0, 0, 0, 5]            # walker 1 moved once
    np.testing.assert_allclose(diagnostics.acceptance_fraction(chain), [0.75, 0.25])


# -- model comparison -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def c3_laplace():
    data = aeframe.get_datasource("simulated-frequency", aircraft="c3", noise_relative=0.05,
                                  seed=9, n_freq=50).load()
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)
        for name in ("full", "rigid"):
            m = aeframe.get_model(name, "c3")
            fd = aeframe.get_estimator("fd-mle", noise="known").fit(m, data)
            out[name] = fd.to_inference_data(model=m, data=data, n_draws=250)
    return out, data


def test_psis_loo_prefers_the_full_model_on_flexible_data_and_surfaces_warnings(c3_laplace):
    ids, data = c3_laplace
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        comp = diagnostics.compare_models(ids)
    assert comp.best == "full" and comp.ranking == ["full", "rigid"]
    assert comp.loo["full"].elpd > comp.loo["rigid"].elpd
    # every captured arviz warning is re-issued as an EstimationWarning naming the candidate
    est_w = [str(w.message) for w in rec if issubclass(w.category, EstimationWarning)]
    assert set(comp.warnings) <= set(est_w)
    for name, res in comp.loo.items():
        if res.n_bad:
            assert any(m.startswith(f"{name}:") and "Pareto" in m for m in comp.warnings)
    assert all(m.split(":")[0] in ("full", "rigid", "compare") for m in comp.warnings)
    assert "elpd_loo" in str(comp)


def test_comparison_input_errors(c3_laplace, toy_mcmc):
    ids, _ = c3_laplace
    with pytest.raises(InputError, match="at least two"):
        diagnostics.compare_models({"full": ids["full"]})
    with pytest.raises(DataError, match="different data"):
        diagnostics.compare_models({"full": ids["full"], "toy": toy_mcmc[0]})
    bare = inference.build_inference_data({"Cz_alpha": np.zeros((1, 10))})
    with pytest.raises(InputError, match="log_likelihood"):
        inference.loo(bare)


def _idata_of(seed: int, names=("a", "b"), n_draws: int = 50):
    from aeframe.core.data import FrequencyResponseData
    rng = np.random.default_rng(seed)
    omega = np.linspace(0.5, 10.0, 7)
    data = FrequencyResponseData(omega=omega * (1 + seed), response=rng.standard_normal((7, 2, 1))
                                 + 1j * rng.standard_normal((7, 2, 1)),
                                 output_names=[f"y{seed}", "q"], input_names=["delta"])
    post = {n: rng.standard_normal((4, n_draws)) for n in names}
    post[names[0]][0, 0] = np.nan          # a NaN survives (NaN != NaN must still be written)
    attrs = {"model": "toy", "estimator": f"est-{seed}" * (seed + 1), "converged": seed % 2 == 0,
             "log_likelihood_at_estimate": float(rng.standard_normal()),
             "true_values": {"a": float(seed), "b": [1, 2, seed]}}
    return inference.build_inference_data(post, observed=data, attrs=attrs)


def _same_attrs(x, y) -> bool:
    """Attribute dicts equal, values compared as arrays (netCDF attrs read back as numpy arrays,
    e.g. empty ones under arviz 1.x, where ``==`` of the dicts is ambiguous)."""
    return set(x) == set(y) and all(np.array_equal(np.asarray(x[k]), np.asarray(y[k])) for k in x)


def test_netcdf_bytes_later_files_of_a_layout_read_back_as_written_whole(tmp_path):
    """netcdf_bytes fills later files of a layout into the first (h5netcdf-written) one: what
    ``arviz.from_netcdf`` reads from them must equal the InferenceData and what h5netcdf writes
    whole (values, dtypes, variable attrs, group and root attrs)."""
    az = pytest.importorskip("arviz")
    from aeframe.inference import adapter
    adapter._TEMPLATES.clear()
    cases = [_idata_of(0), _idata_of(1), _idata_of(2), _idata_of(3, names=("a", "b", "c")),
             _idata_of(4, n_draws=60), _idata_of(5)]
    for k, idata in enumerate(cases):
        fast = tmp_path / f"fast{k}.nc"
        fast.write_bytes(inference.netcdf_bytes(idata))
        whole = inference.save_netcdf(idata, tmp_path / f"whole{k}.nc")
        a, b = az.from_netcdf(str(fast)), az.from_netcdf(str(whole))
        assert inference.groups(a) == inference.groups(b) == inference.groups(idata)
        for g in inference.groups(idata):
            da, db, di = a[g], b[g], idata[g]
            assert set(da.variables) == set(db.variables) == set(di.variables)
            for v in di.variables:
                np.testing.assert_array_equal(da[v].values, di[v].values)
                assert da[v].dtype == db[v].dtype and _same_attrs(da[v].attrs, db[v].attrs)
            assert _same_attrs(dict(da.attrs), dict(di.attrs))
        assert _same_attrs(dict(a.attrs), dict(b.attrs))
        assert inference.get_attrs(inference.load_netcdf(fast))["true_values"] == \
            {"a": float(k), "b": [1, 2, k]}
    # layouts: (a, b, 50 draws) x3 share one, the 3-parameter and 60-draw files make their own
    assert len(adapter._TEMPLATES) == 3
