"""Frequency-domain maximum likelihood (output error) with Cramér-Rao bounds."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from aeframe.core.data import FrequencyResponseData, check_input_separability
from aeframe.core.errors import EstimationWarning, InputError
from aeframe.core.estimator import Estimator, require_model
from aeframe.core.model import Model
from aeframe.core.result import EstimationResult
from aeframe.estimation import identifiability as ident_
from aeframe.estimation.frequency import (  # noqa: F401  (as_frequency_data: the plugin's name)
    FrequencyProblem,
    as_frequency_data,
    frequency_view,
)
from aeframe.estimation.optimizer import LMSettings, levenberg_marquardt
from aeframe.estimation.results import (
    frequency_covariance,
    parameter_notes,
    point_result,
)
from aeframe.estimation.settings import output_selection
from aeframe.estimation.transient import TRANSIENT_MODES
from aeframe.inference import covariance as robust
from aeframe.inference.likelihood import complex_gaussian_loglik


class FrequencyDomainMLE(Estimator):
    r"""Maximum likelihood in the frequency domain (output error), Gauss-Newton/Levenberg-Marquardt.

    The residual at each frequency :math:`e_k = z_k - H(j\omega_k;\theta)` is modelled as circular
    complex Gaussian noise, independent between outputs with variance :math:`R_j` for output
    *j*. The negative log-likelihood

    .. math::

        \mathcal{L}(\theta, R) = \sum_k \sum_j |e_{kj}|^2 / R_j + N \sum_j \log(\pi R_j)

    is minimized by relaxation: Levenberg-Marquardt in :math:`\theta` on the exact model
    sensitivities with :math:`R` fixed, then :math:`R_j = \overline{|e_{kj}|^2}`, repeated until
    both settle. :math:`R_j` is floored at ``floor`` times the output's mean power so an exactly
    matching model (noise-free data) does not divide by zero. The Cramér-Rao bound is the inverse
    Fisher information :math:`\left(2\,\mathrm{Re}\sum_k S_k^H R^{-1} S_k\right)^{-1}`,
    :math:`S = \partial H/\partial\theta`.

    Parameters
    ----------
    noise
        ``"estimate"`` (relaxation, the default and the usual flight-test practice), ``"known"``
        (use the data's ``noise_std``), or ``"auto"`` (known when the data carry it).
    max_iter
        Maximum Levenberg-Marquardt iterations in total.
    tol
        Convergence tolerance on the relative cost change; the steps must also be below 1e-4
        standard errors (or 1e-8 of the value) and the re-estimated noise settle to 1e-5: the
        stopping rule of the shared optimizer, :mod:`aeframe.estimation.optimizer`.
    floor
        Relative floor on the residual variance of each output.
    correlation_limit
        Warn when an estimated pair of parameters is more correlated than this.
    outputs
        Output channels to fit (default: every channel of the data, each of which must be a
        model output; see :func:`as_frequency_data`).
    covariance
        What ``result.covariance`` (and ``std``) is: ``"white"`` (the Cramér-Rao bound above),
        ``"coloured"`` (sandwich whose score covariance uses the residual spectrum smoothed over
        neighbouring frequencies, cross-output terms included: the frequency-domain counterpart
        of Morelli & Klein's correction, see
        :func:`aeframe.inference.covariance.smoothed_frequency_meat`), ``"sandwich"`` (White's
        misspecification-robust sandwich from each bin's score products) or ``"auto"``
        (default: ``"white"`` for simulated data with white noise, ``"coloured"`` for recorded
        data and simulated records with turbulence). Whenever it is not ``"white"`` the white
        bound is kept as ``result.covariance_crb`` / ``std_crb``. See
        :mod:`aeframe.inference.covariance` and ``docs/uncertainty.md``.
    half_width
        ``"coloured"``: neighbouring frequencies on each side over which the residual spectrum
        is smoothed.
    transient
        ``"auto"`` (default), ``"estimate"`` or ``"none"``: estimate the transient (leakage)
        term :math:`C(j\omega I-A)^{-1}\Delta x` of a record's Fourier transform, one real
        :math:`\Delta x = x(0)-x(T)` per record, as nuisance parameters
        (:mod:`aeframe.estimation.transient`; its uncertainty is in the standard errors, the
        values in ``result.info["transient_dx"]``). ``"auto"``: for the transform of a record
        on its own Fourier bins, not for exact or simulated frequency responses.
    adequacy
        Run the model-adequacy checks (:func:`aeframe.inference.diagnostics.adequacy`: residual
        whiteness across frequency) and add a warning when one fails.
    """

    accepts = ("FrequencyResponseData", "objects with to_frequency_data()")

    def __init__(self, noise: str = "estimate", max_iter: int = 100, tol: float = 1e-10,
                 floor: float = 1e-12, correlation_limit: float = 0.98,
                 outputs: Sequence[str] | None = None, covariance: str = "auto",
                 half_width: int = 3, adequacy: bool = True, transient: str = "auto") -> None:
        self.noise = noise
        self.max_iter = max_iter
        self.tol = tol
        self.floor = floor
        self.correlation_limit = correlation_limit
        self.outputs = outputs
        self.covariance = covariance
        self.half_width = half_width
        self.adequacy = adequacy
        self.transient = transient

    def check_settings(self) -> None:
        if not isinstance(self.noise, str) or self.noise not in ("estimate", "known", "auto"):
            raise InputError(f"unknown noise mode {self.noise!r}", field="fd-mle.noise",
                             fix="use 'estimate', 'known' or 'auto'")
        if isinstance(self.max_iter, bool) or not (isinstance(self.max_iter, int)
                                                   and self.max_iter > 0):
            raise InputError(f"max_iter must be a positive integer, got {self.max_iter!r}",
                             field="fd-mle.max_iter", fix="e.g. max_iter=100")
        for name, lo, hi in (("tol", 0.0, np.inf), ("floor", 0.0, 1.0),
                             ("correlation_limit", 0.0, 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= v <= hi:
                raise InputError(f"{name} must be a number in [{lo:g}, {hi:g}], got {v!r}",
                                 field=f"fd-mle.{name}", fix="use the default or a small "
                                 "positive number")
        output_selection(self.outputs, "fd-mle.outputs")
        if not isinstance(self.transient, str) or self.transient not in TRANSIENT_MODES:
            raise InputError(f"unknown transient mode {self.transient!r}",
                             field="fd-mle.transient", fix="use 'auto', 'estimate' or 'none'")

    def _validate(self, data: FrequencyResponseData) -> str:
        self.check_settings()
        mode = self.noise
        relative = bool(data.metadata.get("noise_std_relative", False))
        if mode == "auto":
            mode = "known" if data.noise_std is not None and not relative else "estimate"
        if mode == "known" and data.noise_std is None:
            raise InputError("noise='known' but the data carry no noise_std",
                             field="fd-mle.noise", fix="use noise='estimate' or give noise_std")
        if mode == "known" and relative:
            raise InputError("noise='known' but the data's noise_std is only relative (the sensor "
                             "noise level of the record is unknown)", field="fd-mle.noise",
                             fix="use noise='estimate' or give the record's noise_std")
        if self.covariance not in ("auto", *robust.COVARIANCE_MODES):
            raise InputError(f"unknown covariance {self.covariance!r}", field="fd-mle.covariance",
                             fix="use 'auto', 'white', 'coloured' or 'sandwich'")
        if isinstance(self.half_width, bool) or not (isinstance(self.half_width, int)
                                                     and self.half_width >= 1):
            raise InputError(f"half_width must be an integer >= 1, got {self.half_width!r}",
                             field="fd-mle.half_width", fix="e.g. half_width=3")
        return mode

    def _covariance_mode(self, data: FrequencyResponseData) -> str:
        """``auto``: white only for simulated data whose noise is white by construction."""
        if self.covariance != "auto":
            return self.covariance
        meta = data.metadata
        simulated = "true_values" in meta
        return "white" if simulated and not meta.get("turbulence") else "coloured"

    def fit(self, model: Model, data: Any) -> EstimationResult:
        """Estimate ``model``'s free parameters from frequency responses ``data``."""
        model = require_model(model, "fd-mle")
        self.check_settings()
        inseparable = check_input_separability(data, model)     # a record's inputs, by name
        data = as_frequency_data(data, model, self.outputs)     # inputs in the model's order
        model, held = frequency_view(model, data)
        if held:
            warnings.warn(f"fd-mle holds {held} at their values: offsets and measurement biases "
                          "act at zero frequency, which the frequency domain excludes (estimate "
                          "them in the time domain, or fix them)", EstimationWarning,
                          stacklevel=2)
        mode = self._validate(data)
        names = model.free_names
        lo, hi = model.parameters.bounds
        problem = FrequencyProblem(model, data, mode, self.floor, transient=self.transient)
        start = problem.start(np.clip(model.theta0, lo, hi))
        run = levenberg_marquardt(problem, np.clip(model.theta0, lo, hi), lo, hi,
                                  self._lm_settings(), point=start)
        theta, pt = run.x, run.point
        notes = inseparable + ([] if run.converged else [f"fd-mle did not converge: {run.message}"])

        # Cramér-Rao bound from the Fisher information at the estimate
        # unidentifiable parameters: std inf, the others' bounds those of the fit without them
        fisher = problem.fisher(pt)
        ident, crb, weak = ident_.information_bound(fisher, names, lo, hi)
        ok = ident.identifiable
        notes += weak
        if names:
            notes += parameter_notes(crb, names, theta, lo, hi, self.correlation_limit)
        cov, cov_mode = crb, self._covariance_mode(data)
        cov_info: dict[str, Any] = {"covariance_mode": cov_mode}
        if names and cov_mode != "white":
            coloured, cov_mode, extra = frequency_covariance(
                cov_mode, fisher, problem.W, pt.dH, pt.e, problem.z, self.half_width,
                inverse=None if ident.all else ident_.restricted_inverse(fisher, ok))
            cov = crb if coloured is None else ident_.with_unidentified(coloured, ident)
            cov_info.update(extra, covariance_mode=cov_mode)
        for n in notes:
            warnings.warn(n, EstimationWarning, stacklevel=2)
        result = self._result(model, data, problem, run, crb, cov, cov_mode, mode, notes,
                              {"fisher": fisher.tolist(), **cov_info,
                               **problem.transient_info(pt)})
        ident_.finish(result, ident, ident_.at_bounds(theta, lo, hi), names)
        return result

    def _lm_settings(self) -> LMSettings:
        """The shared optimizer's stopping rule with fd-mle's ``max_iter`` and ``tol``."""
        return LMSettings(max_iter=self.max_iter, tol=self.tol)

    def _result(self, model: Model, data: FrequencyResponseData, problem: FrequencyProblem,
                run: Any, crb: np.ndarray, cov: np.ndarray, cov_mode: str, mode: str,
                notes: list[str], info: dict[str, Any]) -> EstimationResult:
        pt = run.point
        var = 1.0 / problem.W
        predicted = FrequencyResponseData(
            data.omega, pt.H, data.output_names, data.input_names, data.output_units,
            data.input_units,
            metadata={"source": f"{model.name or type(model).__name__} at fd-mle estimate"})
        result = point_result(
            model, self.name or "fd-mle", run.x, cov,
            covariance_crb=None if cov_mode == "white" else crb,
            covariance_kind="crb" if cov_mode == "white" else cov_mode,
            cost=problem.cost(pt),
            log_likelihood=float(complex_gaussian_loglik(pt.e, var)),  # what mcmc samples
            residuals=pt.e, predicted=predicted, converged=run.converged,
            n_iterations=run.n_iterations, message=run.message, warnings=notes,
            info={"noise_mode": mode, "noise_variance": problem.variance().tolist(),
                  "output_names": list(data.output_names), "cost_history": run.cost_history[1:],
                  "settings": self.get_params(), "n_points": int(problem.z.size), **info})
        if self.adequacy:
            from aeframe.inference.diagnostics import adequacy
            adequacy(result, weights=problem.W, stacklevel=4)
        return result

