r"""Frequency-response error: estimated (MIMO) frequency responses as data, with ML bounds.

The fit of NASA's X-56A identification (Grauer & Boucher, Aerospace 6(2), 2019; Morelli & Klein,
*Aircraft System Identification*, 2nd ed., Sec. 7.4): the data are frequency responses
:math:`\hat H(\omega_k)` estimated from a record -- by :mod:`aeframe.signals.mimo` for any number
of inputs, each point with its standard deviation -- or read from a frequency file, and

.. math::

    J(\theta) = \sum_k \sum_{y,u} c_{kyu}\,
        \frac{|H_{yu}(j\omega_k;\theta) - \hat H_{yu}(\omega_k)|^2}{\sigma_{kyu}^2}

is minimized by the shared Levenberg-Marquardt optimizer on the model's exact sensitivities
(:class:`~aeframe.estimation.frequency.FrequencyProblem` with the data's per-point variances and
the point weights :math:`c`). With :math:`c = 1` and the reported :math:`\sigma` this is maximum
likelihood for independent circular complex Gaussian errors of the response estimates, and the
Cramér-Rao bound is :math:`(2\,\mathrm{Re}\sum S^H \Sigma^{-1} S)^{-1}`.

Under turbulence the gust drives every output at once: the errors of the outputs at one
frequency and input are correlated. When the responses carry their covariance across outputs
(:attr:`aeframe.signals.mimo.MimoResponse.covariance`), ``noise_correlation="auto"`` fits by
generalized least squares per (frequency, input) block, :math:`\sum e^H C_s^{-1} e` with the
covariance shrunk toward its diagonal (:func:`aeframe.signals.mimo_noise.shrink_to_diagonal`:
it is a sample covariance of ``dof`` noise vectors), through ``FrequencyProblem``'s
``whitening``; the bound is then :math:`(2\,\mathrm{Re}\sum S^H C_s^{-1} S)^{-1}`.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any, cast

import numpy as np

from aeframe.core.data import FrequencyResponseData, check_input_separability
from aeframe.core.errors import DataError, EstimationWarning, InputError
from aeframe.core.estimator import Estimator, require_model
from aeframe.core.model import Model
from aeframe.core.result import EstimationResult
from aeframe.estimation import identifiability as ident_
from aeframe.estimation.frequency import FrequencyProblem, as_frequency_data, frequency_view
from aeframe.estimation.optimizer import LMSettings, levenberg_marquardt
from aeframe.estimation.results import (
    frequency_covariance,
    parameter_notes,
    point_result,
)
from aeframe.estimation.settings import output_selection
from aeframe.inference.likelihood import complex_gaussian_loglik
from aeframe.signals.mimo import MimoResponse, mimo_response
from aeframe.signals.mimo_noise import shrink_to_diagonal


def coherence_weight(coherence: np.ndarray) -> np.ndarray:
    r"""Tischler's coherence weighting (CIFER; Tischler & Remple, *Aircraft and Rotorcraft System
    Identification*, 2nd ed., Eq. 11.8): :math:`[1.58\,(1 - e^{-\gamma^2})]^2`, about 1 at
    :math:`\gamma^2 = 1` and 0.6 at 0.6."""
    g = np.clip(np.asarray(coherence, dtype=float), 0.0, 1.0)
    return (1.58 * (1.0 - np.exp(-g))) ** 2


class FrequencyResponseError(Estimator):
    r"""Frequency-response-error fit of a model to estimated frequency responses (see the module).

    Parameters
    ----------
    noise
        ``"known"``: the responses' reported standard deviations are the errors' (maximum
        likelihood, the default through ``"auto"`` when the data carry absolute ones);
        ``"estimate"``: their shape per point is kept and one scale per output estimated from
        the residuals (relaxation), for uncertainties known only relatively; ``"auto"``.
    points
        OMS responses (:func:`aeframe.signals.mimo.oms_response`) are measured at each input's
        own harmonics and interpolated between them to the common grid. ``"own"`` fits each
        input's response at its own harmonics only (interpolated points are linear combinations
        of their neighbours: counting them too would count the same information twice and
        shrink the bounds); ``"grid"`` fits every point as given; ``"auto"`` (default):
        ``"own"`` where the data say which points those are, else ``"grid"``.
    weighting
        ``"uncertainty"`` (default: the inverse variances, maximum likelihood) or
        ``"coherence"``: times :func:`coherence_weight` of each point's coherence (Tischler's
        practice); the estimate is then not maximum likelihood and its covariance is the
        sandwich with the reported variances (exact for independent points).
    method
        Records: the MIMO estimator, ``"auto"``, ``"oms"`` or ``"spectral"``
        (:func:`aeframe.signals.mimo.mimo_response`).
    n_noise
        Records, OMS: noise-only bins averaged for each point's uncertainty.
    nperseg
        Records, conditioned spectra: Welch segment length (default N // 8).
    max_iter, tol
        The shared optimizer's stopping rule (:mod:`aeframe.estimation.optimizer`).
    floor
        Relative floor on each output's variance level (``noise="estimate"``).
    correlation_limit
        Warn when an estimated pair of parameters is more correlated than this.
    outputs
        Output channels to fit (default: every channel of the data, each a model output).
    covariance
        ``"white"`` (default: the bound from the reported point uncertainties, which already
        hold the noise's colour: each point's is measured next to it) or ``"sandwich"``
        (White's, from each point's score products: robust to misreported uncertainties).
    adequacy
        Run the residual-whiteness check across frequency (each input's points in turn) and
        warn when it fails.
    noise_correlation
        ``"auto"`` (default): the errors' covariance across outputs where the responses carry
        it (a record or a :class:`MimoResponse`; with ``noise="known"`` and
        ``weighting="uncertainty"``), generalized least squares per (frequency, input) block
        (see the module); ``"full"``: the same, an error without it; ``"none"``: every point
        independent (the weighting before; right for sensor noise, optimistic under
        turbulence).
    """

    accepts = ("MimoResponse", "FrequencyResponseData with noise_std",
               "TimeSeriesData (responses by aeframe.signals.mimo)")

    def __init__(self, noise: str = "auto", points: str = "auto",
                 weighting: str = "uncertainty", method: str = "auto", n_noise: int = 24,
                 nperseg: int | None = None, max_iter: int = 100, tol: float = 1e-10,
                 floor: float = 1e-12, correlation_limit: float = 0.98,
                 outputs: Sequence[str] | None = None, covariance: str = "white",
                 adequacy: bool = True, noise_correlation: str = "auto") -> None:
        self.noise = noise
        self.points = points
        self.weighting = weighting
        self.method = method
        self.n_noise = n_noise
        self.nperseg = nperseg
        self.max_iter = max_iter
        self.tol = tol
        self.floor = floor
        self.correlation_limit = correlation_limit
        self.outputs = outputs
        self.covariance = covariance
        self.adequacy = adequacy
        self.noise_correlation = noise_correlation

    def check_settings(self) -> None:
        for name, allowed in (("noise", ("auto", "known", "estimate")),
                              ("points", ("auto", "own", "grid")),
                              ("weighting", ("uncertainty", "coherence")),
                              ("method", ("auto", "oms", "spectral")),
                              ("covariance", ("white", "sandwich")),
                              ("noise_correlation", ("auto", "full", "none"))):
            v = getattr(self, name)
            if not isinstance(v, str) or v not in allowed:
                raise InputError(f"unknown {name} {v!r}", field=f"fre.{name}",
                                 fix="use " + ", ".join(repr(a) for a in allowed))
        for name, least in (("max_iter", 1), ("n_noise", 2), ("nperseg", 8)):
            v = getattr(self, name)
            if name == "nperseg" and v is None:
                continue
            if isinstance(v, bool) or not (isinstance(v, int) and v >= least):
                raise InputError(f"{name} must be an integer >= {least}, got {v!r}",
                                 field=f"fre.{name}", fix="use the default")
        for name, lo, hi in (("tol", 0.0, np.inf), ("floor", 0.0, 1.0),
                             ("correlation_limit", 0.0, 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= v <= hi:
                raise InputError(f"{name} must be a number in [{lo:g}, {hi:g}], got {v!r}",
                                 field=f"fre.{name}", fix="use the default or a small "
                                 "positive number")
        output_selection(self.outputs, "fre.outputs")

    # -- data -------------------------------------------------------------------------------
    def responses(self, data: Any, model: Model
                  ) -> tuple[FrequencyResponseData, np.ndarray | None, list[str],
                             tuple[np.ndarray, float] | None]:
        """The frequency responses to fit (outputs and inputs in the model's order), the mask of
        each input's own points (``None``: every point), the separability notes, and the
        errors' covariance across outputs with its degrees of freedom (``None``: not given)."""
        notes: list[str] = []
        if not isinstance(data, MimoResponse | FrequencyResponseData):
            if not hasattr(data, "inputs") or not hasattr(data, "dt"):
                raise DataError(f"got {type(data).__name__}; fre fits frequency responses",
                                field="data", fix="pass a MimoResponse, frequency-response "
                                "data with noise_std, or a time record")
            notes = check_input_separability(data, model)
            ins = [u for u in model.input_names if u in data.input_names]
            opts: dict[str, Any] = {"n_noise": self.n_noise} if self.method != "spectral" else {}
            if self.method != "oms" and self.nperseg is not None:
                opts["nperseg"] = self.nperseg
            data = mimo_response(data, self.method, inputs=ins or None, **opts)
        own, cov = None, None
        if isinstance(data, MimoResponse):
            if data.covariance is not None:
                cov = (data.covariance, float(data.dof), list(data.output_names))
            if data.own is not None:
                own = np.stack([np.isclose(data.omega[:, None], o["omega"][None, :],
                                           rtol=1e-9, atol=0.0).any(axis=1)
                                for o in data.own], axis=1)               # (n_freq, n_in)
            data = data.to_frequency_data()
        src = str(data.metadata.get("source", "frequency-response data"))
        if data.noise_std is None:
            raise DataError("the frequency responses carry no uncertainty (noise_std): fre "
                            "weights every point by it", source=src, field="noise_std",
                            fix="estimate the responses with aeframe.signals.mimo, give "
                                "<out>/<in>_std columns in the frequency file, or use fd-mle")
        points = self.points
        if points == "own" and own is None:
            raise InputError("points='own' needs the OMS estimate of the responses (a record or "
                             "a MimoResponse of orthogonal multisines)", field="fre.points",
                             fix="use points='grid' for these data")
        if points == "grid":
            own = None
        if own is not None and not own.any(axis=0).all():
            raise DataError("an input has none of its own harmonics on the responses' grid",
                            source=src, field="omega", fix="use the default grid of "
                            "oms_response, or points='grid'")
        full = data
        data = as_frequency_data(data, model, self.outputs)
        # as_frequency_data puts the columns in the model's order; each input's own points too
        own = None if own is None else own[:, [full.input_names.index(u)
                                               for u in data.input_names]]
        mask = None if own is None else np.broadcast_to(own[:, None, :], data.response.shape)
        block = None
        if cov is not None:      # the fitted outputs and inputs of each block, in their order
            rows = [cov[2].index(o) for o in data.output_names]
            cols = [full.input_names.index(u) for u in data.input_names]
            block = (cov[0][:, cols][:, :, rows][:, :, :, rows], cov[1])
        if self.weighting == "coherence":
            coh = full.metadata.get("coherence")
            if coh is None or np.shape(coh) != full.response.shape:
                raise DataError("weighting='coherence' but the responses carry no coherence",
                                source=src, field="coherence",
                                fix="estimate them with aeframe.signals.mimo or give <out>/<in>"
                                    "_coh columns; or use weighting='uncertainty'")
            rows = [full.output_names.index(o) for o in data.output_names]
            cols = [full.input_names.index(u) for u in data.input_names]
            cw = coherence_weight(np.asarray(coh)[:, rows][:, :, cols])
            mask = cw if mask is None else mask * cw
        return data, mask, notes, block

    # -- the fit ----------------------------------------------------------------------------
    def fit(self, model: Model, data: Any) -> EstimationResult:
        """Estimate ``model``'s free parameters from frequency responses ``data``."""
        model = require_model(model, "fre")
        self.check_settings()
        data, c, notes, block = self.responses(data, model)
        relative = bool(data.metadata.get("noise_std_relative", False))
        mode = self.noise if self.noise != "auto" else ("estimate" if relative else "known")
        if mode == "known" and relative:
            raise InputError("noise='known' but the data's noise_std is only relative",
                             field="fre.noise", fix="use noise='estimate'")
        if mode == "estimate":     # keep each point's reported shape, estimate its level
            data.metadata["noise_profile"] = True
        model, held = frequency_view(model, data)
        if held:
            warnings.warn(f"fre holds {held} at their values: offsets and biases act at zero "
                          "frequency, which frequency responses exclude", EstimationWarning,
                          stacklevel=2)
        names = model.free_names
        lo, hi = model.parameters.bounds
        whitening, shrinkage = self._whitening(data, block, mode)
        problem = FrequencyProblem(model, data, mode, self.floor, point_weights=c,
                                   whitening=whitening)
        start = problem.start(np.clip(model.theta0, lo, hi))
        run = levenberg_marquardt(problem, np.clip(model.theta0, lo, hi), lo, hi,
                                  LMSettings(max_iter=self.max_iter, tol=self.tol), point=start)
        theta, pt = run.x, run.point
        notes += [] if run.converged else [f"fre did not converge: {run.message}"]

        # the information of the weighted fit; with coherence weights the sandwich with the
        # reported variances V: (S^H W S)^-1 S^H W V W S (S^H W S)^-1
        fisher = problem.fisher(pt)
        ident, crb, weak = ident_.information_bound(fisher, names, lo, hi)
        ok, cov = ident.identifiable, crb
        notes += weak
        kind, info = "crb", cast(dict[str, Any], {})
        if names and self.weighting == "coherence":
            meat = problem.fisher(pt, problem.W**2 * problem.point_variance())
            inv = ident_.restricted_inverse(fisher, ok)
            cov, kind = ident_.with_unidentified(inv @ meat @ inv, ident), "sandwich"
            # the white bound kept beside it: what the unweighted (ML) fit of these points reaches
            W0 = np.where(problem.W > 0, 1.0 / problem.point_variance(), 0.0)
            crb = ident_.information_covariance(problem.fisher(pt, W0), ident)
        if names:
            notes += parameter_notes(cov, names, theta, lo, hi, self.correlation_limit)
        if names and self.covariance == "sandwich":
            robust_cov, mode_used, info = frequency_covariance(
                "sandwich", fisher, problem.W, problem.white(pt.dH), problem.white(pt.e),
                problem.white(problem.z), 1,
                inverse=None if ident.all else ident_.restricted_inverse(fisher, ok))
            if robust_cov is not None:
                cov, kind = ident_.with_unidentified(robust_cov, ident), mode_used
        for n in notes:
            warnings.warn(n, EstimationWarning, stacklevel=2)
        info.update(noise_correlation="none" if whitening is None else "full",
                    **({} if shrinkage is None else {"shrinkage": shrinkage}))
        result = self._result(model, data, problem, run, crb, cov, kind, mode, notes, c,
                              {"fisher": fisher.tolist(), **info})
        ident_.finish(result, ident, ident_.at_bounds(theta, lo, hi), names)
        return result

    def _whitening(self, data: FrequencyResponseData, block: tuple[np.ndarray, float] | None,
                   mode: str) -> tuple[np.ndarray | None, dict[str, float] | None]:
        """Inverse Cholesky factors of each block's shrunk covariance (``None``: independent
        points) and the shrinkage's summary."""
        use = self.noise_correlation
        if use == "auto":
            use = "full" if (block is not None and mode == "known"
                             and self.weighting == "uncertainty") else "none"
        if use == "none":
            return None, None
        if block is None or mode != "known" or self.weighting != "uncertainty":
            raise InputError("noise_correlation='full' needs responses that carry their "
                             "covariance across outputs (a record or a MimoResponse), "
                             "noise='known' and weighting='uncertainty'",
                             field="fre.noise_correlation", fix="use 'auto' or 'none'")
        assert data.noise_std is not None
        C = np.array(block[0], dtype=complex)
        p = C.shape[-1]
        # the diagonal is the (floored) variance the points are fitted with
        C[:, :, np.arange(p), np.arange(p)] = np.transpose(data.noise_std, (0, 2, 1)) ** 2
        Cs, lam = shrink_to_diagonal(C, block[1])
        Linv = np.linalg.inv(np.linalg.cholesky(Cs))
        if block[1] < 3 * p:     # E[C^-1] of n samples in p dims is n/(n - p) Sigma^-1
            warnings.warn(f"the errors' covariance across {p} outputs is estimated from "
                          f"{block[1]:g} noise vectors per point: the bounds are optimistic "
                          "(measured 1.8 x at 8 OMS noise bins for 5 outputs, 1.3 x with "
                          "conditioned spectra of 11 averages)", EstimationWarning, stacklevel=3)
        return Linv, {"mean": float(np.mean(lam)), "min": float(np.min(lam)),
                      "dof": float(block[1])}

    def _result(self, model: Model, data: FrequencyResponseData, problem: FrequencyProblem,
                run: Any, crb: np.ndarray, cov: np.ndarray, kind: str, mode: str,
                notes: list[str], c: np.ndarray | None, info: dict[str, Any]) -> EstimationResult:
        pt = run.point
        used = np.ones(pt.e.shape, bool) if c is None else c > 0
        var = problem.point_variance()
        ew = problem.white(pt.e)
        if problem.whitening is None:
            loglik = float(complex_gaussian_loglik(pt.e[used][:, None, None],
                                                   var[used][:, None, None]))
        else:       # log N(e; 0, C) per block = -|L^-1 e|^2 - p log(pi) + 2 sum log|diag L^-1|
            ld = np.log(np.abs(np.diagonal(problem.whitening, axis1=2, axis2=3)))  # (f, u, y)
            loglik = float(np.sum(np.where(used, -np.abs(ew) ** 2 - np.log(np.pi)
                                           + 2 * np.transpose(ld, (0, 2, 1)), 0.0)))
        predicted = FrequencyResponseData(
            data.omega, pt.H, data.output_names, data.input_names, data.output_units,
            data.input_units, metadata={"source": f"{model.name or type(model).__name__} at "
                                                  "fre estimate"})
        result = point_result(
            model, self.name or "fre", run.x, cov,
            covariance_crb=None if kind == "crb" else crb, covariance_kind=kind,
            cost=problem.cost(pt),
            log_likelihood=loglik,
            residuals=np.where(used, pt.e, 0.0), predicted=predicted, converged=run.converged,
            n_iterations=run.n_iterations, message=run.message, warnings=notes,
            info={"noise_mode": mode, "noise_variance": problem.variance().tolist(),
                  "output_names": list(data.output_names), "cost_history": run.cost_history[1:],
                  "settings": self.get_params(), "n_points": int(used.sum()),
                  "points": "own" if c is not None and not np.all(c > 0) else "grid",
                  "weighting": self.weighting, **info})
        if self.adequacy:
            from aeframe.inference.diagnostics import adequacy
            adequacy(result, standardized=_standardized_own(ew, problem.W, used),
                     stacklevel=4)
        return result


def _standardized_own(e: np.ndarray, W: np.ndarray, used: np.ndarray) -> np.ndarray:
    """Standardized residuals of each input at its own points, ``(n, n_out, n_in)`` (every input
    cut to the fewest points any has), for the whiteness test across frequency."""
    r = e * np.sqrt(W)
    cols = [r[used[:, :, j].any(axis=1), :, j] for j in range(r.shape[2])]
    n = min(x.shape[0] for x in cols)
    return np.stack([x[:n] for x in cols], axis=2)
