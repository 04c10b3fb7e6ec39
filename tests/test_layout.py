"""The layered layout's contracts: old module paths, per-set parameter versions, the Likelihood
interface that mcmc samples, StateSpace validation."""

from __future__ import annotations

import importlib
import pickle
import sys
import warnings

import numpy as np
import pytest

import aeframe
from aeframe.core.parameters import Parameter, ParameterSet
from aeframe.inference.likelihood import (
    FrequencyLikelihood,
    Likelihood,
    likelihood_class,
    likelihood_for,
)


@pytest.mark.parametrize("old, name, new", [
    ("statespace", "SchurFrequencyResponse", "aeframe.lti.engine"),
    ("statespace", "modal_statespace", "aeframe.aero.equations"),
    ("statespace", "StateSpace", "aeframe.lti.statespace"),
    ("study", "expand_jobs", "aeframe.studies.jobs"),
    ("study", "job_paths", "aeframe.studies.store"),
    ("aeroelastic", "ModalModel", "aeframe.aero.modal"),
    ("data", "FrequencyResponseData", "aeframe.core.data"),
    ("plotting", "run_plot", "aeframe.cli.plot"),
])
def test_old_module_paths_warn_and_resolve(old, name, new):
    sys.modules.pop(f"aeframe.{old}", None)
    with pytest.warns(DeprecationWarning, match=new.replace(".", r"\.")):
        mod = importlib.import_module(f"aeframe.{old}")
    assert getattr(mod, name) is getattr(importlib.import_module(new), name)
    with pytest.raises(AttributeError, match="moved to"):
        mod.no_such_name  # noqa: B018


def test_old_attribute_access_on_the_package():
    sys.modules.pop("aeframe.registry", None)
    with pytest.warns(DeprecationWarning):
        reg = aeframe.registry
    assert reg.REGISTRY is aeframe.core.registry.REGISTRY


def test_version_comes_from_the_distribution_metadata():
    from importlib.metadata import version
    assert aeframe.__version__ == version("aeframe")


def test_parameter_set_version_is_per_set_and_survives_pickling():
    a = ParameterSet([Parameter("x", 1.0), Parameter("y", 2.0)])
    b = ParameterSet([Parameter("z", 3.0)])
    va, vb = a.version, b.version
    a["x"].value = 5.0
    assert a.version > va and b.version == vb          # an edit elsewhere does not touch b
    c = pickle.loads(pickle.dumps(a))
    vc = c.version
    c["y"].value = 7.0
    assert c.version > vc and a["y"].value == 2.0      # the copy tracks its own members


def test_model_linearization_follows_edits_through_the_set_version():
    model = aeframe.get_model("rigid", "c2")
    w = np.array([1.0, 3.0])
    h0 = model.frequency_response(w)
    model.parameters["Cm_alpha"].value *= 2.0
    h1 = model.frequency_response(w)
    assert not np.allclose(h0, h1)


def test_frequency_likelihood_is_registered_for_frequency_data():
    data = aeframe.get_datasource("simulated-frequency", aircraft="c2", noise_relative=0.02,
                                  seed=3, n_freq=20).load()
    model = aeframe.get_model("rigid", "c2")
    assert likelihood_class(data) is FrequencyLikelihood
    like = likelihood_for(model, data, "sampled")
    assert isinstance(like, Likelihood)
    assert like.nuisance_names == [f"log_sigma_{o}" for o in data.output_names]
    # output_rms against a hand computation on the data
    np.testing.assert_allclose(like.output_rms(),
                               np.sqrt(np.mean(np.abs(data.response) ** 2, axis=(0, 2))))
    with pytest.raises(aeframe.DataError, match="no likelihood is registered"):
        likelihood_for(model, object())


@pytest.mark.filterwarnings("ignore::aeframe.EstimationWarning")
def test_mcmc_samples_a_user_likelihood():
    """A Likelihood the sampler has never seen (a Gaussian in theta with known mean and std):
    the posterior mean and std must match the closed form (flat prior inside wide bounds)."""
    model = aeframe.get_model("rigid", "c2")
    model.fix(model.free_names)
    model.free(["Cm_alpha"])
    # bounds a few hundred sd wide: the prior start is then a real burn-in, not a search of
    # [-18, 15] (from there a straggler walker survives the tau-based burn-in: see the notes)
    model.parameters["Cm_alpha"].lower, model.parameters["Cm_alpha"].upper = -2.5, -0.5
    mu, sd = -1.5, 0.01

    class Gauss(Likelihood):
        noise = "known"

        def __init__(self):
            self.model, self.data = model, None

        @property
        def output_names(self):
            return ["x"]

        def __call__(self, theta, nuisance=None, *, per_output=False):
            th = np.atleast_2d(theta)[:, 0]
            ll = -0.5 * ((th - mu) / sd) ** 2
            return ll[:, None] if per_output else ll

        def predictive(self, theta, rng, nuisance=None):
            th = np.atleast_2d(theta)
            ll = self(th)[:, None, None, None]
            return {"log_likelihood": ll, "model": th[:, :1, None, None] + 0j,
                    "replicate": th[:, :1, None, None] + 0j, "sigma": np.full((len(th), 1), sd)}

        def output_rms(self):
            return np.ones(1)

        def fingerprint(self):
            return b"gauss"

    est = aeframe.get_estimator("mcmc", start="prior", nwalkers=32, max_steps=3000, n_tau=40,
                                seed=1, progress=False, predictive=False)
    prob, names = est.log_probability(model, Gauss())
    assert names == ["Cm_alpha"]
    x = np.array([[mu], [mu + sd]])
    lp = prob(x)
    np.testing.assert_allclose(lp[1] - lp[0], -0.5)     # the sampler sees exactly our likelihood
    res = est.fit(model, Gauss())
    # posterior N(mu, sd^2): mean within 4 MC standard errors, std within 15 %. (With 16 walkers
    # and n_tau=20 the tau-based burn-in of a prior start leaves 1-2 walkers still contracting:
    # std 1.0-1.17x sd over seeds 0-3; recorded in the issue notes.)
    ess = res.info["n_draws"] / max(res.info["tau_max"], 1.0)
    assert abs(res.estimates["Cm_alpha"] - mu) < 4 * sd / np.sqrt(ess)
    assert res.std["Cm_alpha"] == pytest.approx(sd, rel=0.15)
    assert res.predicted is None and res.residuals is None


def test_statespace_validates_shapes_and_names():
    A = np.eye(2)
    ss = aeframe.StateSpace(A, np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1)))
    assert ss.output_names == ["y1"] and ss.input_names == ["u1"] and ss.state_names == ["x1", "x2"]
    with pytest.raises(ValueError, match="inconsistent shapes"):
        aeframe.StateSpace(A, np.ones((3, 1)), np.ones((1, 2)), np.zeros((1, 1)))
    with pytest.raises(ValueError, match="output_names has 2 names"):
        aeframe.StateSpace(A, np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1)),
                           output_names=["a", "b"])


def test_no_deprecation_warning_from_the_package_itself():
    code = ("import warnings; warnings.simplefilter('error', DeprecationWarning); "
            "import aeframe, aeframe.studies, aeframe.cli, aeframe.testing, aeframe_plugins.mcmc, "
            "aeframe_plugins.kalman, aeframe_plugins.timedomain, aeframe_plugins.fdmle")
    import subprocess
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    warnings.simplefilter("default")


@pytest.mark.parametrize("old, name, new, new_mod", [
    ("statespace", "assemble", "modal_statespace", "aeframe.aero.equations"),
    ("report", "plot_forest", "plot_study_forest", "aeframe.studies.figures"),
])
def test_renamed_names_resolve_from_old_paths_with_a_warning(old, name, new, new_mod):
    sys.modules.pop(f"aeframe.{old}", None)
    with pytest.warns(DeprecationWarning):
        mod = importlib.import_module(f"aeframe.{old}")
    with pytest.warns(DeprecationWarning, match=new):
        obj = getattr(mod, name)
    assert obj is getattr(importlib.import_module(new_mod), new)


def test_inference_hdi_names_renamed_with_a_warning():
    from aeframe import inference
    x = np.linspace(0.0, 1.0, 1001)
    with pytest.warns(DeprecationWarning, match="sample_hdi"):
        lo, hi = inference.hdi_of(x, 0.5)
    assert (lo, hi) == inference.sample_hdi(x, 0.5)
    assert hi - lo == pytest.approx(0.5, abs=2e-3)        # uniform sample: width = prob
