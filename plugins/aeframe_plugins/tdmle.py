r"""Time-domain maximum likelihood (output error): ``td-mle``.

The workhorse of flight-test identification (SIDPAC ``oe``, FVSysID ``ml_oem``), on any
:class:`~aeframe.core.model.Model`. The model's continuous state space is sampled exactly for the record's
input hold (:mod:`aeframe.lti.discrete`), simulated, and compared with the measured outputs:

.. math::

    x_{n+1} = \Phi(\theta) x_n + \Gamma_0(\theta) u_{n-k} + \Gamma_1(\theta) u_{n-k-1},\qquad
    \hat y_n = C(\theta) x_n + D(\theta) u_n + b,\qquad x_0 = x_{0,r},

with one initial state :math:`x_{0,r}` and one output bias :math:`b_r` per manoeuvre *r*
(nuisance parameters), and the residual :math:`v_n = y_n - \hat y_n` modelled as white Gaussian
noise with a diagonal covariance :math:`R`. The negative log-likelihood

.. math::

    \mathcal L(\theta, R) = \tfrac12 \sum_n v_n^T R^{-1} v_n + \tfrac N2 \log\det(2\pi R)

is minimized by *relaxation*: with :math:`R` fixed, bounded (active-set) Levenberg-Marquardt
steps on the exact output sensitivities
:math:`S_n = \partial\hat y_n/\partial(\theta, x_0, b)`; then :math:`R_{jj} = \overline{v_j^2}`
(floored); repeated until :math:`R` settles. Cramér-Rao bound :math:`M^{-1}`,
:math:`M = \sum_n S_n^T R^{-1} S_n`, with the nuisance parameters in :math:`M` (their uncertainty
propagates into the reported bounds of :math:`\theta`).

Coloured residuals (Morelli & Klein): with the residual autocovariance
:math:`\hat R_{vv}(k)` the estimate's covariance is
:math:`M^{-1}\big[\sum_{i,j} S_i^T R^{-1}\hat R_{vv}(i-j)R^{-1}S_j\big]M^{-1}`; see
:class:`TimeDomainMLE` for the settings and
:func:`aeframe.inference.covariance.coloured_middle` for the computation.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from aeframe.core.data import TimeSeriesData, check_input_separability
from aeframe.core.errors import AeframeError, EstimationWarning, InputError
from aeframe.core.estimator import Estimator
from aeframe.core.model import Model
from aeframe.core.nonlinear import NonlinearModel
from aeframe.core.result import EstimationResult
from aeframe.estimation import identifiability as ident_
from aeframe.estimation.nonlinear import NonlinearTimeProblem, nonlinear_records
from aeframe.estimation.optimizer import LMResult, LMSettings, levenberg_marquardt
from aeframe.estimation.results import (  # noqa: F401  (choose_lag: the plugin's name since 0.2)
    choose_lag,
    parameter_notes,
    point_result,
    std_of,
    time_covariances,
    time_fit_metrics,
    time_whiteness,
)
from aeframe.estimation.time_domain import DELAY_PREFIX, TimeProblem, time_records

COVARIANCES = ("auto", "white", "coloured", "colored", "sandwich")
HOLDS = ("auto", "zoh", "zoh-mid")
NOISE_MODES = ("estimate", "known")


def _field(name: str) -> str:
    return f"td-mle.{name}"


class TimeDomainMLE(Estimator):
    r"""Maximum likelihood output error in the time domain, with coloured-residual bounds.

    Parameters
    ----------
    estimate_x0
        Estimate each manoeuvre's initial state: ``"auto"`` (default), ``True``, ``False`` or a
        list of state names. ``"auto"`` estimates it unless the record declares its initial state
        (``metadata["initial_state"]``, or a simulated record that started at trim): a recording
        never starts exactly at the trim the estimator assumes.
    estimate_bias
        Estimate a constant bias per output and manoeuvre: ``"auto"`` (default: on recorded data,
        not on simulated records, which carry none), ``True``, ``False`` or a list of outputs.
    covariance
        Which covariance the result reports (its ``covariance`` and ``std``):
        ``"white"`` (Cramér-Rao bound :math:`M^{-1}`), ``"coloured"`` (Morelli-Klein, residual
        autocorrelation truncated at ``max_lag``), ``"sandwich"`` (misspecification-robust
        Newey-West: :math:`M^{-1}BM^{-1}` with the Bartlett-weighted autocovariance of the
        per-sample scores; also robust to non-stationary, non-Gaussian residuals), or ``"auto"``
        (default): ``"coloured"`` unless every record is a simulation with white sensor noise and
        no turbulence, where the white bound is exact. The white bound is always in
        ``info["std_crb"]``.
    max_lag
        Truncation lag (samples) of the coloured and sandwich forms: ``"auto"`` (default: where
        the residual autocorrelation has decayed, :func:`choose_lag`) or an integer.
    noise
        ``"estimate"`` (default: relaxation, :math:`R` re-estimated from the residuals) or
        ``"known"`` (the data's ``noise_std``).
    hold
        Input hold: ``"auto"`` (the record's ``metadata["input_hold"]``: ``"zoh"`` as recorded;
        measured inputs and ``"zoh-mid"`` as a mid-interval hold, the sample acting from half a
        sample before to half a sample after its time stamp), ``"zoh"`` or ``"zoh-mid"``.
    max_iter
        Maximum Jacobian evaluations (Gauss-Newton iterations) in total.
    tol
        Convergence in the parameters: relative cost change below ``tol`` and the last step below
        1e-4 standard errors. :math:`R` is re-estimated after every accepted step that lowers the
        cost by less than 10 % and at convergence; the fit ends when it then moves by less than
        1e-5 (relative; the parameters move by ~1e-6 standard errors for such a change).
    floor
        Floor on each output's residual variance, relative to the output's mean square.
    correlation_limit
        Warn when two estimated parameters are more correlated than this.
    whiteness_lags
        Lags of the whiteness check (default ``min(20, N // 5)``).
    max_outer
        Maximum re-estimations of :math:`R` (relaxation passes).
    start
        Where the iterations start: ``"model"`` (default: the model's current values) or the
        name of another registered estimator whose estimates on the (first) record are the start,
        e.g. ``"eq-error"`` (equation error: quick, and close when the states are recorded).

    Notes
    -----
    Bounds: the model's parameter bounds are enforced by a projected, active-set
    Levenberg-Marquardt iteration (FVSysID's bounded-variable Gauss-Newton): a parameter on a
    bound whose gradient points out of the box is held there, the damped Gauss-Newton step of the
    others is solved on the scaled information matrix :math:`J^TR^{-1}J`, the trial point is
    clipped into the box and accepted only if the cost decreases (else the damping grows
    tenfold). At the end every parameter is interior with a zero gradient or on a bound with the
    gradient pointing out (the KKT conditions). It needs only the information matrix and the
    gradient, which the bounds need anyway; scipy's ``least_squares(method="trf")`` (the first
    implementation) factorizes the whole ``(N n_y) x n_p`` Jacobian by SVD at every iteration,
    which on the HFB-320 record cost more than the simulation. Nuisance parameters are
    unbounded. A parameter ending on a bound is warned about: its bound is then not a
    Cramér-Rao bound.

    Delays: a model parameter named ``delay_<input>`` (seconds) delays that input exactly
    (fractional-sample split of the ZOH interval, :mod:`aeframe.lti.discrete`); free, it is
    estimated with its exact sensitivity (the state part; the feed-through of a held input is
    piecewise constant in the delay). A model whose own ``A, B, C, D`` depend on such a parameter
    implements the delay itself and td-mle leaves it alone.

    Multiple manoeuvres: pass a list of ``TimeSeriesData``; each has its own initial state and
    biases, the model parameters and the noise covariance (per output channel) are common.
    """

    accepts = ("TimeSeriesData", "list of TimeSeriesData")
    _relax_below = 0.1      # re-estimate R once an accepted step gains less than this (relative)
    _r_tol = 1e-5           # ... and stop when it moves by less than this (relative)

    def __init__(self, estimate_x0: Any = "auto", estimate_bias: Any = "auto",
                 covariance: str = "auto", max_lag: Any = "auto", noise: str = "estimate",
                 hold: str = "auto", max_iter: int = 200, tol: float = 1e-8, floor: float = 1e-12,
                 correlation_limit: float = 0.98, whiteness_lags: int | None = None,
                 max_outer: int = 30, start: str = "model") -> None:
        self.estimate_x0 = estimate_x0
        self.estimate_bias = estimate_bias
        self.covariance = covariance
        self.max_lag = max_lag
        self.noise = noise
        self.hold = hold
        self.max_iter = max_iter
        self.tol = tol
        self.floor = floor
        self.correlation_limit = correlation_limit
        self.whiteness_lags = whiteness_lags
        self.max_outer = max_outer
        self.start = start

    # -- settings ------------------------------------------------------------------------------
    def _validate(self) -> None:
        if self.covariance not in COVARIANCES:
            raise InputError(f"unknown covariance {self.covariance!r}", field=_field("covariance"),
                             fix="use 'auto', 'white', 'coloured' or 'sandwich'")
        if self.noise not in NOISE_MODES:
            raise InputError(f"unknown noise mode {self.noise!r}", field=_field("noise"),
                             fix="use 'estimate' or 'known'")
        if self.hold not in HOLDS:
            raise InputError(f"unknown hold {self.hold!r}", field=_field("hold"),
                             fix="use 'auto', 'zoh' or 'zoh-mid'")
        if not isinstance(self.start, str) or not self.start:
            raise InputError(f"start must be 'model' or an estimator's name, got {self.start!r}",
                             field=_field("start"), fix="e.g. start='eq-error'")
        for name in ("max_iter", "max_outer"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise InputError(f"{name} must be a positive integer, got {v!r}",
                                 field=_field(name), fix=f"e.g. {name}=100")
        if not (self.max_lag == "auto" or (isinstance(self.max_lag, int | np.integer)
                                           and not isinstance(self.max_lag, bool)
                                           and self.max_lag >= 0)):
            raise InputError(f"max_lag must be 'auto' or an integer >= 0, got {self.max_lag!r}",
                             field=_field("max_lag"), fix="e.g. max_lag='auto' or max_lag=50")
        if self.whiteness_lags is not None and not (
                isinstance(self.whiteness_lags, int | np.integer) and self.whiteness_lags >= 1):
            raise InputError(f"whiteness_lags must be a positive integer or None, got "
                             f"{self.whiteness_lags!r}", field=_field("whiteness_lags"),
                             fix="e.g. whiteness_lags=20")
        for name, lo, hi in (("tol", 0.0, 1.0), ("floor", 0.0, 1.0),
                             ("correlation_limit", 0.0, 1.0)):
            v = getattr(self, name)
            try:
                ok = lo < float(v) <= hi
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise InputError(f"{name} must be in ({lo:g}, {hi:g}], got {v!r}",
                                 field=_field(name), fix=f"e.g. {name}={getattr(type(self)(), name)}")

    # -- fit ----------------------------------------------------------------------------------
    def fit(self, model: Model | NonlinearModel, data: Any) -> EstimationResult:
        """Estimate ``model``'s free parameters from one record or a list of records.

        Parameters
        ----------
        model
            Any :class:`~aeframe.core.model.Model`, or a :class:`~aeframe.core.nonlinear.NonlinearModel`
            (RK4 at the sample rate, mid-interval hold as FVSysID's averaging; absolute signals).
        data
            A :class:`~aeframe.core.data.TimeSeriesData` or a list of them (fitted jointly).

        Returns
        -------
        EstimationResult
            ``covariance``/``std`` as chosen by ``covariance``; ``info`` holds ``std_crb`` (white),
            the other covariances computed, the nuisance estimates per record, the noise
            variances, the whiteness statistics and fit metrics per output.
        """
        self._validate()
        problem: TimeProblem
        if isinstance(model, NonlinearModel):   # f and h, simulated by RK4 (estimation.nonlinear)
            states = list(model.state_names)
            recs = nonlinear_records(model, data, hold=self.hold, estimate_x0=self.estimate_x0,
                                     estimate_bias=self.estimate_bias)
            problem = NonlinearTimeProblem(model, recs, self.noise, self.floor)
        else:
            ss = model.statespace()
            states = list(ss.state_names) or [f"x{i}" for i in range(ss.A.shape[0])]
            recs = time_records(model, data, states, hold=self.hold,
                                estimate_x0=self.estimate_x0, estimate_bias=self.estimate_bias)
            problem = TimeProblem(model, recs, self.noise, self.floor)
        if self.start != "model":       # e.g. equation error's estimates, through the registry
            problem.phi0[:problem.k] = self._start_values(model, data, problem)
        first = problem.start(_field("start") if self.start != "model" else "theta0")
        run = levenberg_marquardt(problem, problem.phi0, problem.lower, problem.upper,
                                  LMSettings(max_iter=self.max_iter, tol=self.tol,
                                             max_relax=self.max_outer), point=first)
        notes = check_input_separability(data, model) + (
            [] if run.converged else [f"td-mle did not converge: {run.message}"])
        if self.noise == "estimate":
            problem.R = problem.noise_from(run.point)
        return self._result(model, problem, run, states, notes)

    def _start_values(self, model: Model | NonlinearModel, data: Any, problem: TimeProblem) -> np.ndarray:
        """Start values from another estimator fitted to the first record, clipped; model unchanged."""
        from aeframe.core.registry import get_estimator
        first = data[0] if isinstance(data, list | tuple) else data
        try:
            est = get_estimator(self.start).fit(model, first).estimates   # it leaves model as is
        except AeframeError as exc:
            raise InputError(f"the start estimator {self.start!r} failed: {exc}",
                             field=_field("start"),
                             fix="start from the model's values (start='model')") from None
        theta = np.array([est[n] for n in model.free_names], dtype=float)
        return np.clip(theta, problem.lower[:problem.k], problem.upper[:problem.k])

    def _covariances(self, problem: TimeProblem, run: LMResult, notes: list[str]
                     ) -> tuple[dict[str, np.ndarray], str, dict[str, Any], bool,
                                ident_.Identifiability]:
        """The white bound (nuisance parameters in the information, so their uncertainty
        propagates), the coloured/sandwich forms, the one reported and whether the residuals
        are at the noise floor (an exact fit)."""
        k = problem.k
        M, Gs = problem.information(run.point)
        every = problem.names + problem.nuisance_names()
        ident, white, weak = ident_.information_bound(M, every, problem.lower, problem.upper,
                                                      nuisance=True)
        ok = ident.identifiable
        # unidentifiable parameters held fixed for the others' bounds (std inf for them; the
        # white bound already is M^-1 when all are identifiable)
        Minv = white if ident.all else ident_.restricted_inverse(M, ok)
        notes += weak
        notes += ident_.nuisance_notes(ident, k, every)
        resid = problem.residuals(run.point)
        at_floor = bool(np.all(problem.R <= problem.r_floor * (1 + 1e-9)))
        kind = "coloured" if self.covariance == "colored" else self.covariance
        if kind == "auto":
            white_ok = all(r.simulated and not r.data.metadata.get("turbulence")
                           for r in problem.recs)
            kind = "white" if white_ok else "coloured"
        covs, lag_info = time_covariances(  # coloured: autocovariance corrected for the fit (issue 20)
            Minv, Gs, resid, problem.pooled(resid), problem.chan, kind=kind, max_lag=self.max_lag,
            at_floor=at_floor, sandwich=self.covariance == "sandwich", sensitivities=run.point.jacobians())
        if not ident.all:
            covs = {c: ident_.with_unidentified(v, ident) for c, v in covs.items()}
        kind_used = kind
        if kind not in covs:
            kind_used = "white"
            notes.append(f"covariance='{kind}' needs residuals above the noise floor; the white "
                         "bound is reported (exact fit)")
        okk = np.flatnonzero(ok[:k])
        if kind_used != "white" and np.linalg.eigvalsh(covs[kind_used][np.ix_(okk, okk)]).min(
                initial=0.0) < 0:
            notes.append(f"the {kind_used} covariance is not positive semi-definite at lag "
                         f"{lag_info.get('max_lag')}; the white bound is reported")
            kind_used = "white"
        return covs, kind_used, lag_info, at_floor, ident

    def _nuisance(self, problem: TimeProblem, phi: np.ndarray, std_full: np.ndarray,
                  states: list[str]) -> list[dict[str, Any]]:
        """Per record: the initial state and biases estimated, with their std."""
        out = []
        for r, o in zip(problem.recs, problem.offsets, strict=True):
            nx = int(r.x0_free.sum())
            x0 = r.x0_value.copy()
            x0[r.x0_free] = phi[o:o + nx]
            outs = [str(problem.model.output_names[i]) for i in r.out_idx]
            free_states = np.array(states)[r.x0_free]
            free_bias = np.array(outs)[r.bias_free]
            out.append({
                "source": r.source, "x0": dict(zip(states, x0.tolist(), strict=True)),
                "x0_estimated": [str(s_) for s_ in free_states],
                "x0_std": {str(s_): float(std_full[o + q]) for q, s_ in enumerate(free_states)},
                "bias": {str(b): float(phi[o + nx + q]) for q, b in enumerate(free_bias)},
                "bias_std": {str(b): float(std_full[o + nx + q]) for q, b in enumerate(free_bias)},
                "n_samples": int(r.y.shape[0]), "dt": r.dt, "hold": r.hold})
        return out

    def _result(self, model: Model | NonlinearModel, problem: TimeProblem, run: LMResult,
                states: list[str], notes: list[str]) -> EstimationResult:
        k, names, phi = problem.k, problem.names, run.x
        covs, kind_used, lag_info, at_floor, ident = self._covariances(problem, run, notes)
        cov_white = covs["white"]
        cov_full = covs[kind_used]
        cov = cov_full[:k, :k]
        std_full, std_white = std_of(cov_full), std_of(cov_white)
        theta = phi[:k]
        resid = problem.residuals(run.point)
        if at_floor:
            whit_info: dict[str, Any] = {"tested": False,
                                         "reason": "residuals at the noise floor (exact fit)"}
            checks: list[dict[str, Any]] = []
        else:
            whit_info, checks = time_whiteness(problem.pooled(resid), problem.channels,
                                               self.whiteness_lags, covs, std_white, k,
                                               kind_used)
        lo, hi = model.parameters.bounds
        notes += parameter_notes(cov, names, theta, lo, hi, self.correlation_limit)
        for msg in notes:
            warnings.warn(msg, EstimationWarning, stacklevel=3)
        cost, loglik = problem.log_likelihood(resid)
        nuisance = self._nuisance(problem, phi, std_full, states)
        yhat = [yh for yh, _ in run.point.sims]
        predicted = [TimeSeriesData(r.data.t, r.u, yh, list(model.input_names),
                                    [model.output_names[i] for i in r.out_idx],
                                    metadata={"source": f"{model.name or type(model).__name__}"
                                              f" at td-mle estimate ({r.source})"})
                     for r, yh in zip(problem.recs, yhat, strict=True)]
        m = len(model.input_names)
        info: dict[str, Any] = {
            "covariance_kind": kind_used,
            "std_crb": dict(zip(names, std_white[:k].tolist(), strict=True)),
            "covariance_white": cov_white[:k, :k].tolist(),
            **{f"covariance_{c}": v[:k, :k].tolist() for c, v in covs.items() if c != "white"},
            "std_coloured": (dict(zip(names, std_of(covs["coloured"])[:k].tolist(), strict=True))
                             if "coloured" in covs else None),
            **lag_info,
            "noise_mode": self.noise, "noise_variance": problem.R.tolist(),
            "output_names": problem.channels, "noise_history": problem.noise_history,
            "cost_history": run.cost_history, "whiteness": whit_info,
            "fit_metrics": time_fit_metrics([r.y for r in problem.recs], yhat, problem.chan,
                                            problem.channels),
            "nuisance": nuisance, "estimate_x0": [x["x0_estimated"] for x in nuisance],
            "estimate_bias": [list(x["bias"]) for x in nuisance],
            "relaxation_passes": run.relaxation_passes,
            "function_evaluations": run.n_evaluations + (2 if problem.P > k else 1),  # start incl.
            "n_samples": int(sum(e.shape[0] for e in resid)), "n_records": len(problem.recs),
            "settings": self.get_params(), "predicted": predicted}
        if problem.any_delay:
            info["delays"] = (
                {DELAY_PREFIX + model.input_names[j]: "estimated" for j in problem.delay_free}
                | {DELAY_PREFIX + model.input_names[j]: float(problem.delay_fixed[j])
                   for j in range(m) if problem.delay_fixed[j] != 0})
        result = point_result(
            model, self.name or "td-mle", theta.copy(), cov, cost=cost, log_likelihood=loglik,
            residuals=np.concatenate(resid, axis=0) if len(resid) > 1 else resid[0],
            predicted=None, converged=run.converged, n_iterations=run.n_iterations,
            message=run.message, warnings=notes, info=info,
            covariance_kind="crb" if kind_used == "white" else kind_used,
            covariance_crb=None if kind_used == "white" else cov_white[:k, :k],
            covariance_coloured=(covs["coloured"][:k, :k] if "coloured" in covs
                                 and kind_used != "coloured" else None))
        # a failed whiteness check is a "model adequacy:" warning, counted by result.flagged
        from aeframe.inference.diagnostics import adequacy
        adequacy(result, estimator_checks=checks, test_residuals=False, stacklevel=4)
        ident_.finish(result, ident, ident_.at_bounds(phi, problem.lower, problem.upper),
                      problem.names + problem.nuisance_names())
        return result
