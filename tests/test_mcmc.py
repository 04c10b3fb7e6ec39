"""The emcee estimator against closed-form posteriors, the Cramér-Rao bound and coverage statistics."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import aeframe
from aeframe import inference
from aeframe.core.errors import EstimationWarning, InputError, ParameterError
from aeframe.core.model import Model
from aeframe.core.parameters import Parameter, ParameterSet
from aeframe.core.priors import Normal, Prior, Uniform
from aeframe.lti.statespace import StateSpace

POLES = (1.0, 5.0)


class LinearToy(Model):
    """H = [a G1 + b G2, b G1] with G_i = 1/(s + p_i): the response is linear in (a, b) through C."""

    name = "linear-toy"

    def __init__(self, a=1.0, b=-0.5, priors=None, bounds=None):
        pri = priors or {}
        bnd = bounds or {}
        self.parameters = ParameterSet(
            Parameter(n, v, free=True, prior=pri.get(n), lower=bnd.get(n, (-np.inf, np.inf))[0],
                      upper=bnd.get(n, (-np.inf, np.inf))[1]) for n, v in (("a", a), ("b", b)))

    def assemble(self, v):
        a, b = v["a"], v["b"]
        A = np.diag([-POLES[0], -POLES[1]])
        B = np.ones((2, 1))
        C = np.array([[a, b], [b, 0.0 * a]])
        return StateSpace(A, B, C, np.zeros((2, 1)), state_names=["x1", "x2"],
                          input_names=["u"], output_names=["y1", "y2"], output_units=["", ""],
                          input_units=[""])


def toy_regressors(w):
    g1, g2 = 1.0 / (1j * w + POLES[0]), 1.0 / (1j * w + POLES[1])
    phi = np.zeros((w.size, 2, 2), complex)      # (freq, output, parameter)
    phi[:, 0, 0], phi[:, 0, 1], phi[:, 1, 1] = g1, g2, g1
    return phi


def toy_data(seed=0, n=16, std=(0.05, 0.08), theta=(1.0, -0.5), with_std=True):
    w = np.logspace(-1, 1.3, n)
    phi = toy_regressors(w)
    H = phi @ np.asarray(theta)
    rng = np.random.default_rng(seed)
    s = np.asarray(std)[None, :]
    z = H + s * (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape)) / np.sqrt(2)
    return aeframe.FrequencyResponseData(
        w, z[:, :, None], ["y1", "y2"], ["u"],
        noise_std=np.broadcast_to(s[:, :, None], (n, 2, 1)) if with_std else None,
        metadata={"source": "toy", "true_values": {"a": theta[0], "b": theta[1]}})


def fast(**kw):
    base = dict(nwalkers=16, max_steps=3000, check_every=100, seed=3, predictive=False)
    base.update(kw)
    return aeframe.get_estimator("mcmc", **base)


@pytest.mark.slow
def test_conjugate_linear_gaussian_posterior():
    """Normal priors + known noise + linear response: the posterior is Gaussian in closed form."""
    data = toy_data(seed=1)
    pri = {"a": Normal(0.8, 0.05), "b": Normal(-0.4, 0.1)}
    model = LinearToy(priors=pri)
    res = fast().fit(model, data)
    # closed form: precision 2 Re(Phi^H W Phi) + S0^-1, mean P^-1 (2 Re(Phi^H W z) + S0^-1 mu0)
    phi = toy_regressors(data.omega)
    W = 1.0 / data.noise_std[:, :, 0] ** 2
    z = data.response[:, :, 0]
    prec = 2 * np.real(np.einsum("fjk,fj,fjl->kl", phi.conj(), W, phi)) + np.diag([1 / .05**2, 1 / .1**2])
    lin = 2 * np.real(np.einsum("fjk,fj,fj->k", phi.conj(), W, z)) + np.array([.8 / .05**2, -.4 / .1**2])
    cov = np.linalg.inv(prec)
    mean = cov @ lin
    sd = np.sqrt(np.diag(cov))
    assert res.info["stopped_by"] == "autocorrelation"
    mc = np.array([res.info["diagnostics"][n]["mcse_mean"] for n in ("a", "b")])
    assert np.all(np.abs(res.theta - mean) < 4 * mc + 1e-3 * sd)
    assert np.all(np.abs(np.sqrt(np.diag(res.covariance)) / sd - 1) < 0.12)
    r_exact = cov[0, 1] / (sd[0] * sd[1])
    assert abs(res.correlation[0, 1] - r_exact) < 0.08
    # the prior pulls the estimate away from least squares: the test would notice ignoring it
    ls = np.linalg.solve(prec - np.diag([1 / .05**2, 1 / .1**2]),
                         lin - np.array([.8 / .05**2, -.4 / .1**2]))
    assert np.max(np.abs(mean - ls) / sd) > 1.0
    # the summaries in info are the posterior's
    post = res.info["posterior"]["a"]
    assert post["hdi_low"] < mean[0] < post["hdi_high"]
    assert abs(post["median"] - mean[0]) < 0.2 * sd[0]


@pytest.mark.slow
def test_marginal_noise_matches_inverse_gamma_and_sampled_noise_recovers_sigma():
    data = toy_data(seed=2, n=60, with_std=False)
    model = LinearToy(bounds={"a": (-5, 5), "b": (-5, 5)})
    res = aeframe.get_estimator("mcmc", nwalkers=16, max_steps=3000, seed=1).fit(model, data)
    assert res.info["noise_mode"] == "marginal"
    idata = res.to_inference_data()
    sig = inference.posterior_draws(idata, ["sigma_y1", "sigma_y2"])
    # sigma^2 | theta ~ InvGamma(N, S): for N = 60 the posterior of sigma is near the true std
    assert abs(np.median(sig["sigma_y1"]) / 0.05 - 1) < 0.15
    assert abs(np.median(sig["sigma_y2"]) / 0.08 - 1) < 0.15
    res_s = aeframe.get_estimator("mcmc", nwalkers=16, max_steps=3000, seed=1, noise="sampled",
                                  predictive=False).fit(LinearToy(bounds={"a": (-5, 5), "b": (-5, 5)}),
                                                        data)
    ps = res_s.info["posterior"]
    assert res_s.info["sampled_names"] == ["a", "b", "log_sigma_y1", "log_sigma_y2"]
    # marginalizing or sampling the noise gives the same posterior of the model parameters
    for n in ("a", "b"):
        assert abs(ps[n]["mean"] - res.info["posterior"][n]["mean"]) < 0.3 * ps[n]["std"]
        assert abs(ps[n]["std"] / res.info["posterior"][n]["std"] - 1) < 0.15
    assert abs(ps["sigma_y1"]["median"] / np.median(sig["sigma_y1"]) - 1) < 0.05


def test_same_seed_same_chain_and_other_seed_differs():
    data = toy_data(seed=3)
    m = LinearToy(priors={"a": Normal(1, 1), "b": Normal(0, 1)})
    kw = dict(max_steps=200, n_tau=1e6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)
        r1, r2, r3 = (fast(seed=s, **kw).fit(m, data) for s in (11, 11, 12))
    d1, d2, d3 = (inference.posterior_draws(r.to_inference_data()) for r in (r1, r2, r3))
    np.testing.assert_array_equal(d1["a"], d2["a"])
    np.testing.assert_array_equal(d1["b"], d2["b"])
    assert not np.array_equal(d1["a"], d3["a"])
    assert r1.info["stopped_by"] == "step cap"
    assert "step cap" in r1.message


def test_vectorized_and_walker_by_walker_agree():
    data = toy_data(seed=4)
    m = LinearToy(priors={"a": Normal(1, 1), "b": Normal(0, 1)})
    kw = dict(max_steps=100, n_tau=1e6, seed=5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)
        rv = fast(**kw).fit(m, data)
        rs = fast(vectorize=False, **kw).fit(m, data)
    np.testing.assert_allclose(rv.theta, rs.theta, rtol=1e-9)


def test_hdf_backend_resumes_to_the_uninterrupted_chain(tmp_path):
    data = toy_data(seed=5)
    m = LinearToy(priors={"a": Normal(1, 1), "b": Normal(0, 1)})
    kw = dict(n_tau=1e6, seed=7, check_every=50)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)
        ref = fast(max_steps=200, **kw).fit(m, data)
        path = tmp_path / "chain.h5"
        first = fast(max_steps=100, backend=str(path), **kw).fit(m, data)
        again = fast(max_steps=200, backend=str(path), **kw).fit(m, data)
    assert first.n_iterations == 100 and again.n_iterations == 200
    assert again.info["resumed_from_step"] == 100
    np.testing.assert_array_equal(inference.posterior_draws(again.idata)["a"],
                                  inference.posterior_draws(ref.idata)["a"])
    # a different problem in the same file is refused
    with pytest.raises(InputError, match="different problem"):
        fast(max_steps=300, backend=str(path), **kw).fit(m, toy_data(seed=6))


def test_too_few_walkers_is_a_named_error():
    with pytest.raises(InputError, match="nwalkers") as exc:
        fast(nwalkers=3).fit(LinearToy(priors={"a": Normal(1, 1), "b": Normal(0, 1)}), toy_data())
    assert exc.value.field == "mcmc.nwalkers" and "4" in exc.value.fix


class NaNAbove(Prior):
    """A broken plug-in prior: NaN density above 1.2."""

    kind = "nan-above"

    def logpdf(self, x):
        x = np.asarray(x, float)
        return np.where(x > 1.2, np.nan, -0.5 * x * x)

    def sample(self, rng, size):
        return rng.normal(0, 0.01, size)

    @property
    def support(self):
        return (-np.inf, np.inf)


def test_nan_log_probability_is_a_named_error():
    m = LinearToy(a=1.0, priors={"a": NaNAbove(), "b": Normal(0, 1)})
    with pytest.raises(ParameterError, match="NaN") as exc:
        fast(start="prior", ball_scale=1.0).fit(m, toy_data(theta=(2.0, -0.5)))
    assert exc.value.field == "log-probability" and "a=" in str(exc.value)


@pytest.mark.parametrize("prior, match", [
    (Uniform(-20.0, 2.0), "extends outside the bounds"),
    (Normal(50.0, 1.0), "median"),
    (aeframe.LogNormal(1.0, 0.1), "entirely outside"),
])
def test_prior_outside_bounds_is_a_named_error(prior, match):
    m = LinearToy(priors={"a": prior, "b": Normal(0, 1)}, bounds={"a": (-10.0, -1.0 + 1e-9)}, a=-1.0)
    with pytest.raises(ParameterError, match=match) as exc:
        fast().fit(m, toy_data())
    assert exc.value.field == "a.prior"


def test_missing_prior_on_unbounded_parameter_and_bad_settings():
    with pytest.raises(ParameterError, match="no prior") as exc:
        fast().fit(LinearToy(priors={"b": Normal(0, 1)}), toy_data())
    assert exc.value.field == "a"
    m = LinearToy(priors={"a": Normal(1, 1), "b": Normal(0, 1)})
    for bad, field in [(dict(noise="guess"), "mcmc.noise"), (dict(start="middle"), "mcmc.start"),
                       (dict(max_steps=0), "mcmc.max_steps"), (dict(n_tau=-1), "mcmc.n_tau"),
                       (dict(priors={"zz": Normal(0, 1)}), "mcmc.priors")]:
        with pytest.raises((InputError, ParameterError)) as exc:
            fast(**bad).fit(m, toy_data())
        assert exc.value.field == field
    with pytest.raises(ParameterError, match="unknown prior kind"):
        fast(priors={"a": {"kind": "cauchy"}}).fit(m, toy_data())
    with pytest.raises(InputError, match="noise='known'"):
        fast(noise="known").fit(m, toy_data(with_std=False))


def test_priors_from_toml_tables_and_default_uniform_from_bounds():
    m = LinearToy(bounds={"a": (-3.0, 3.0), "b": (-3.0, 3.0)})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)
        res = fast(max_steps=100, n_tau=1e6,
                   priors={"a": {"kind": "normal", "mean": 1.0, "std": 0.5}}).fit(m, toy_data())
    assert res.info["priors"]["a"] == {"kind": "normal", "mean": 1.0, "std": 0.5}
    assert res.info["priors"]["b"] == {"kind": "uniform", "lower": -3.0, "upper": 3.0}


def c2_data(seed, n_freq, noise=0.05):
    return aeframe.get_datasource("simulated-frequency", aircraft="c2", noise_relative=noise,
                                  seed=seed, n_freq=n_freq, omega_min=0.3, omega_max=60.0).load()


@pytest.mark.slow
def test_full_model_posterior_agrees_with_fdmle_and_crb():
    data = c2_data(seed=21, n_freq=100)
    model = aeframe.get_model("full", "c2")
    fd = aeframe.get_estimator("fd-mle", noise="known").fit(model, data)
    res = aeframe.get_estimator("mcmc", seed=2).fit(aeframe.get_model("full", "c2"), data)
    assert res.converged, res.message
    rh = inference.rhat(res.idata)
    for n in model.free_names:
        post_sd = res.std[n]
        assert abs(res.estimates[n] - fd.estimates[n]) < 2 * post_sd, n
        assert abs(post_sd / fd.std[n] - 1) < 0.25, n
        assert rh[n] < 1.01, n


@pytest.mark.slow
def test_full_model_credible_intervals_are_calibrated():
    """90 % intervals of the correctly specified full model cover the truth in 80-97 % of 100
    seeded replicates, for every parameter (binomial(100, 0.9): 80 and 97 are beyond 3 sd)."""
    n_rep = 100
    names = None
    hits = None
    # short chains (160 steps, ~12 tau, ~400 effective draws) keep the 100 fits near 40 s; the
    # interval endpoints' Monte-Carlo error then costs well under 1 % coverage
    est = aeframe.get_estimator("mcmc", nwalkers=32, max_steps=160, check_every=160,
                                burn_tau=2.0, predictive=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)
        for rep in range(n_rep):
            data = c2_data(seed=1000 + rep, n_freq=30, noise=0.1)
            model = aeframe.get_model("full", "c2")
            truth = data.metadata["true_values"]
            est.set_params(seed=rep)
            d = inference.posterior_draws(est.fit(model, data).idata)
            if names is None:
                names = model.free_names
                hits = np.zeros(len(names))
            for i, n in enumerate(names):
                lo, hi = np.quantile(d[n], [0.05, 0.95])
                hits[i] += lo <= truth[n] <= hi
    cover = hits / n_rep
    assert np.all((cover >= 0.80) & (cover <= 0.97)), dict(zip(names, cover, strict=True))
