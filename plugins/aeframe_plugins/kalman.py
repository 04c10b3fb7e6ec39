r"""Kalman-filter estimators on the parameter-augmented state: ``ekf`` and ``ukf`` (filterpy).

The wiring of public parts of :mod:`aeframe.estimation`: the augmented model and its initial
distribution (``augmented``), one filter pass through filterpy's public interface and the
innovation sensitivities (``filters``), the smoother (``smoother``), chi-square/NIS/NEES
(``statistics``), the noise settings and their estimation (``noise``) and the coloured-residual
covariance of the estimate (:func:`aeframe.estimation.filter_bounds.innovation_covariances`). Both
filters share everything but the filter pass. **Model adequacy** of every result: innovation
whiteness per output and the mean NIS in its chi-square 95 % band
(:func:`aeframe.inference.diagnostics.adequacy`; a failure is a ``"model adequacy: "`` warning).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from aeframe.core.data import TimeSeriesData
from aeframe.core.errors import DataError, EstimationWarning, InputError
from aeframe.core.estimator import Estimator, require_model
from aeframe.core.model import Model
from aeframe.core.nonlinear import NonlinearModel
from aeframe.core.result import EstimationResult
from aeframe.core.separability import check_input_separability
from aeframe.estimation import identifiability as ident_
from aeframe.estimation.augmented import (  # noqa: F401  (as_time_data: the plugin's name)
    PROPAGATIONS,
    AugmentedModel,
    AugmentedSystem,
    as_time_data,
    augmented_system,
    initial_distribution,
)
from aeframe.estimation.filter_bounds import parameter_covariances
from aeframe.estimation.filters import FilterPass, run_ekf, run_ukf
from aeframe.estimation.noise import (  # noqa: F401  (difference_noise_std: the plugin's name)
    NOISE_METHODS,
    difference_noise_std,
    match_covariance,
    maximise_likelihood,
    measurement_noise,
    noise_floors,
    noise_notes,
    noise_summary,
    process_noise,
)
from aeframe.estimation.results import point_result
from aeframe.estimation.smoother import smoothed_histories
from aeframe.estimation.statistics import (  # noqa: F401  (chi2_quantile: the plugin's name)
    chi2_mean_band,
    chi2_quantile,
    nees_summary,
    nis_band_check,
    symmetric,
)
from aeframe.estimation.time_domain import is_simulated
from aeframe.inference.filterplots import plot_history, plot_innovations  # noqa: F401  (re-exported)

COVARIANCES = ("auto", "coloured", "sandwich", "filter")


class _AugmentedKalman(Estimator):
    r"""Shared code of :class:`ExtendedKalman` and :class:`UnscentedKalman`.

    Parameters
    ----------
    propagation
        ``"expm"`` (exact discretization, default) or ``"rk4"``; a nonlinear model is always
        propagated by its RK4 simulator's step (docs/nonlinear_models.md).
    parameter_noise
        Random-walk intensity of the parameters, :math:`\sigma^2` per second (scalar, per
        parameter, or dict by name); default 0 (constant parameters).
    state_noise
        Process-noise intensity on the model states (continuous PSD per second; scalar, per
        state, or dict by state name); default 0 (the model is taken as exact). Give it for
        turbulence or model mismatch, or ``"estimate"``: estimate the intensities on the states
        that have a measured output of the same name (alpha and q: the force and moment
        equations) by maximising the innovation log-likelihood; a dict may mix numbers and
        ``"estimate"`` (``{"alpha": "estimate", "etadot_1": "estimate", "q": 1e-6}``).
    measurement_noise
        Sensor noise std per measured output (scalar, array or dict by output name). Default: the
        record's ``noise_std`` if it has one; else, on recorded data, ``"estimate"`` from a
        robust third-difference start (:func:`difference_noise_std`), which on its own is the
        white floor of the record, far below its model-error level (HFB-320: NIS ~300, the
        parameters 3 std from td-mle). ``"estimate"``: estimate it from the innovations
        (``noise_method``), starting there and never below ``noise_floor``.
    noise_method
        How estimated noise is found: ``"auto"`` (default) is ``"matching"`` when only the
        measurement noise is estimated and ``"likelihood"`` when process noise is estimated too
        (why: docs/time_domain.md). ``"likelihood"`` maximises the innovation
        log-likelihood :math:`-\tfrac12\sum_n(\nu_n^T S_n^{-1}\nu_n + \log\det S_n)` over the
        log-variances marked for estimation (L-BFGS-B, one filter pass per evaluation: the
        filter-error method, which separates process from measurement noise through the
        innovations' whole time structure); ``"matching"``: measurement noise only, by
        covariance matching :math:`R_{jj} = \overline{\nu_j^2} - \overline{(HP^-H^T)_{jj}}`
        repeated until it settles (cheaper; it cannot tell process from measurement noise, and
        with too much given process noise the estimate falls to its floor).
    noise_floor
        Floor of estimated measurement-noise stds: relative to the starting value (float,
        default 0.1) or a dict of absolute stds by output. An estimate on its floor is reported
        as an :class:`~aeframe.core.errors.EstimationWarning`.
    noise_passes
        Maximum filter passes for noise estimation (default 6 for ``"matching"``, ``40 d + 40``
        for ``"likelihood"`` with ``d`` estimated variances).
    initial_std
        Initial parameter std where a parameter has no proper prior: relative to ``|theta_0|``
        (float, default 0.5), or a dict of absolute stds by name. Parameters with a prior use its
        variance; the initial estimate is always the model's current value.
    initial_state
        ``"measured"`` (default: states with a measured output of the same name, alpha and q,
        start from the first sample; the others at trim, zero) or ``"zero"``.
    initial_state_std
        Initial state std (scalar, per state, or dict). Default: the sensor std for measured
        states, 1e-6 for the others (records that start in trimmed flight).
    biases
        Estimate a constant bias on every measured output (augmented states): ``"auto"``
        (default: on recorded data, i.e. a record without a simulation's metadata, unless the
        model has free ``bias_`` parameters of its own; not on simulations, which carry none),
        ``True`` or ``False``.
    bias_std
        Initial bias std (scalar or dict); default each channel's standard deviation.
    smoother
        Run a Rauch-Tung-Striebel pass (``filterpy.kalman.rts_smoother``); smoothed histories go
        into ``info``.
    jacobian_tol
        ``"expm"`` propagation: parameter movement (``h sum_k |dtheta_k| ||[dA_k, dB_k]||_1``)
        after which the exact discretization and its parameter derivatives are re-evaluated
        (at most 1e-4, ``DISCRETIZATION_TOL``; 0: at every step); in between, their first-order
        expansion (``aeframe.estimation.augmented.AugmentedModel.step_map``).
    covariance
        The reported covariance (``std``): ``"coloured"`` (Morelli-Klein on the innovations of
        the filter with the parameters held at the estimate and their parameter sensitivities,
        :func:`aeframe.estimation.filter_bounds.innovation_covariances`: honest when the innovations
        are correlated or larger than predicted, turbulence or model error), ``"sandwich"``
        (Newey-West), ``"filter"`` (the filter's own final covariance: a white bound) or
        ``"auto"`` (default, as td-mle): ``"coloured"`` unless the record is a simulation with
        white sensor noise and no turbulence, where the filter's bound is exact. The filter's
        covariance is ``covariance_crb`` (``std_crb``) whenever another is reported.
    refine
        With a coloured or sandwich covariance: up to this many Gauss-Newton steps (default 3;
        0: none) from the filter's final estimate to the optimum of its own innovations'
        prediction-error criterion, the estimate that covariance describes
        (:func:`aeframe.estimation.filter_bounds.parameter_covariances`; the filter's own estimate
        is ``info["theta_filter"]``, the histories are the filter's).
    adequacy
        Run the model-adequacy checks on the result (default): innovation whiteness per output
        (Ljung-Box and McLeod-Li on each innovation divided by its predicted std,
        :func:`aeframe.inference.diagnostics.adequacy`) and the mean NIS against its chi-square
        95 % band; a failure is an :class:`~aeframe.core.errors.EstimationWarning` prefixed
        ``"model adequacy: "`` (counted by a study's ``flagged``). ``False``: the NIS band is
        still tested and warned about, not as an adequacy check.
    """

    accepts = ("TimeSeriesData",)

    def __init__(self, propagation: str = "expm", parameter_noise: Any = 0.0,
                 state_noise: Any = 0.0, measurement_noise: Any = None, initial_std: Any = 0.5,
                 initial_state: str = "measured", initial_state_std: Any = None,
                 biases: Any = "auto", bias_std: Any = None, smoother: bool = False,
                 noise_passes: int | None = None, noise_method: str = "auto",
                 noise_floor: Any = 0.1, jacobian_tol: float = 1e-3,
                 adequacy: bool = True, covariance: str = "auto", refine: int = 3) -> None:
        self.propagation, self.parameter_noise, self.state_noise = (propagation, parameter_noise,
                                                                    state_noise)
        self.measurement_noise, self.initial_std = measurement_noise, initial_std
        self.initial_state, self.initial_state_std = initial_state, initial_state_std
        self.biases, self.bias_std, self.smoother = biases, bias_std, smoother
        self.noise_passes, self.noise_method = noise_passes, noise_method
        self.noise_floor, self.jacobian_tol, self.adequacy = noise_floor, jacobian_tol, adequacy
        self.covariance, self.refine = covariance, refine

    def _run(self, sys: AugmentedSystem, z0, P0, Q, R, data, lo, hi, keep: bool) -> FilterPass:
        raise NotImplementedError

    def check_settings(self) -> None:
        self._check()

    def _field(self, setting: str) -> str:
        return f"{self.name or 'kalman'}.{setting}"

    def _check(self) -> None:
        for key, allowed in (("propagation", PROPAGATIONS), ("initial_state", ("measured", "zero")),
                             ("noise_method", NOISE_METHODS)):
            if getattr(self, key) not in allowed:
                raise InputError(f"unknown {key} {getattr(self, key)!r}", field=self._field(key),
                                 fix=f"use one of {allowed}")
        if (self.covariance not in COVARIANCES or self.biases not in ("auto", True, False)
                or not (isinstance(self.refine, int) and self.refine >= 0)):
            raise InputError(f"unknown covariance {self.covariance!r}, biases {self.biases!r} or "
                             f"refine {self.refine!r}", field=self._field("covariance"),
                             fix=f"covariance one of {COVARIANCES}; biases 'auto', True or False;"
                                 " refine an integer >= 0")
        tol = self.jacobian_tol
        if not (isinstance(tol, int | float) and math.isfinite(tol) and tol >= 0):
            raise InputError(f"jacobian_tol must be a finite number >= 0, got {tol!r}",
                             field=self._field("jacobian_tol"),
                             fix="use e.g. 1e-3 (default), or 0 to re-evaluate at every step")
        if self.noise_passes is not None and not (isinstance(self.noise_passes, int)
                                                  and self.noise_passes >= 1):
            raise InputError(f"noise_passes must be a positive integer, got {self.noise_passes!r}",
                             field=self._field("noise_passes"), fix="give e.g. 6, or None")

    def _method(self, estimate_q: bool) -> str:
        """The noise method used: ``"auto"`` resolved by whether process noise is estimated."""
        if self.noise_method == "auto":
            return "likelihood" if estimate_q else "matching"
        return self.noise_method
    def fit(self, model: Model | NonlinearModel, data: Any) -> EstimationResult:
        """Filter the record through the parameter-augmented model.

        Parameters
        ----------
        model
            The model; its free parameters are estimated.
        data
            A :class:`~aeframe.core.data.TimeSeriesData` record.

        Returns
        -------
        EstimationResult
            The final filtered parameters and their covariance block, the innovations as
            residuals, histories and statistics in ``info``.
        """
        model = require_model(model, self.name or "kalman", nonlinear=True)
        self._check()
        data, sys, hold = augmented_system(model, data, biases=self.biases,
                                           propagation=self.propagation,
                                           jacobian_tol=float(self.jacobian_tol))
        y, dt = data.outputs, data.dt
        ny = y.shape[1]
        names = model.free_names
        outputs = list(data.output_names)
        recorded, biases = not is_simulated(data), sys.nb > 0
        mn = self.measurement_noise
        if mn is None and recorded and data.noise_std is None:
            mn = "estimate"                 # the third-difference level is the white floor only
        sig, r_source, estimate_r = measurement_noise(
            mn, data, self._method(False) == "likelihood", self._field("measurement_noise"))
        floor = (noise_floors(self.noise_floor, sig, outputs, self._field("noise_floor"))
                 if estimate_r else np.zeros(ny))
        sig_start = sig.copy()
        z0, P0, measured, started_biased = initial_distribution(
            sys, model, data, sig, initial_state=self.initial_state, initial_std=self.initial_std,
            initial_state_std=self.initial_state_std, bias_std=self.bias_std,
            field=self._field("initial_std"))
        if started_biased:      # the parameters then come out biased (docs/time_domain.md)
            warnings.warn(f"{self.name}: the first sample of {started_biased} includes the free "
                          f"bias_ parameter(s), so the 'measured' initial state starts biased; use "
                          "initial_state='zero' on a record that starts in trim, or give "
                          "initial_state_std", EstimationWarning, stacklevel=2)
        q, est_q = process_noise(self.state_noise, self.parameter_noise, sys.state_names, names,
                                 measured, sys.L, self.noise_method, self._field("state_noise"))
        method = self._method(bool(est_q.any()))
        if estimate_r and method == "likelihood":
            r_source = "estimated (innovation likelihood)"
        lo, hi = (np.asarray(b, dtype=float) for b in model.parameters.bounds)

        def run_with(sig_: np.ndarray, q_: np.ndarray, keep: bool) -> FilterPass:
            return self._run(sys, z0, P0, np.diag(q_ * dt), np.diag(sig_**2), data, lo, hi, keep)

        estimation: dict[str, Any] = {}
        run = None
        if (estimate_r or est_q.any()) and method == "likelihood":
            sig, q, run, estimation = maximise_likelihood(
                run_with, sig, floor, estimate_r, q, est_q, measured, dt, y, self.noise_passes,
                self._field("measurement_noise"))
        elif estimate_r:
            sig, run, estimation = match_covariance(run_with, sig, floor, q, self.noise_passes)
        if run is None or self.smoother:
            run = run_with(sig, q, bool(self.smoother))
        notes = check_input_separability(data, model) + noise_notes(
            estimation, outputs, sys.state_names, sig, sig_start, floor, q, est_q, measured,
            estimate_r)
        noise = noise_summary(sig, r_source, floor if estimate_r else None, q, est_q,
                              sys.state_names, estimation) | {"input_hold": hold,
                                                              "biases_estimated": biases}
        setup = (z0, P0, np.diag(q * dt), np.diag(sig**2))
        return self._result(model, data, sys, run, notes, noise, setup)

    def _result(self, model: Model | NonlinearModel, data: TimeSeriesData, sys: AugmentedSystem,
                run: FilterPass, notes: list[str], noise: dict[str, Any], setup: tuple
                ) -> EstimationResult:
        """The estimates of a finished pass: statistics, checks, histories and the result."""
        names, outputs = model.free_names, list(data.output_names)
        ns, k, nb, ny = sys.ns, sys.k, sys.nb, sys.ny
        n_done, diverged = run.n_done, run.diverged
        if diverged:
            notes.append(f"{self.name} diverged: {diverged}; results are those of the last good "
                         "sample")
        if n_done == 0:
            raise DataError(f"the filter failed on the first sample: {diverged}",
                            source=str(data.metadata.get("source", "data")), field="data",
                            fix="check units, the measurement noise and the initial covariance")
        zs, Pdiag, Pth, innov, S = run.zs, run.Pdiag, run.Pth, run.innov, run.S
        sl = slice(0, n_done)
        z_end = zs[n_done - 1]
        mean_nis = float(np.mean(run.nis))
        band = list(chi2_mean_band(n_done, ny))
        nis_check = nis_band_check(mean_nis, band, n_done, ny)
        if nis_check["failed"] and not self.adequacy:
            notes.append(nis_check["message"])
        if run.n_clipped:
            notes.append(f"parameters were clipped to their bounds at {run.n_clipped} samples")
        info: dict[str, Any] = {
            **run.histories(data.t), "nis": run.nis, "mean_nis": mean_nis, "nis_band_95": band,
            **noise, "output_names": outputs,
            "augmented_names": sys.state_names + names + [f"bias_{o}" for o in outputs][:nb],
            "settings": self.get_params(), "n_samples": n_done, "affine_model": sys.affine,
            "jacobian_updates": sys.n_jacobian_updates,
        }
        lo, hi = (np.asarray(b, dtype=float) for b in model.parameters.bounds)
        kind = self.covariance if self.covariance != "auto" else (
            "filter" if is_simulated(data) and not data.metadata.get("turbulence") else "coloured")
        kind, theta, covs, cov_info, ident = parameter_covariances(
            sys, run, data, setup, lo, hi, kind, notes, self.refine)
        cov = covs[kind] if k else np.zeros((0, 0))
        more, nees_notes = nees_summary(zs[sl, ns:ns + k], Pth[sl], theta, names,
                                        data.metadata.get("true_values") or {}, cov, kind)
        notes += nees_notes
        info.update(more, covariance_kind=kind, **cov_info)
        for msg in notes:
            warnings.warn(msg, EstimationWarning, stacklevel=3)
        if nb:
            info["biases"] = dict(zip(outputs, z_end[ns + k:].tolist(), strict=True))
            info["bias_std"] = dict(zip(outputs, np.sqrt(Pdiag[n_done - 1, ns + k:]).tolist(),
                                        strict=True))
        if self.smoother and n_done > 1:
            info.update(smoothed_histories(run, ns, k))
        # plain lists: the result's JSON summary (to_dict/save) carries the histories as well
        info = {key: (v.tolist() if isinstance(v, np.ndarray) else v) for key, v in info.items()}
        result = point_result(
            model, self.name or "kalman", theta, cov, covariance_kind=kind,
            covariance_crb=None if kind == "filter" else covs["filter"],
            covariance_coloured=covs.get("coloured") if kind == "sandwich" else None,
            cost=float(np.sum(run.nis)), log_likelihood=float(run.loglik), residuals=innov[sl],
            predicted=None, converged=not diverged, n_iterations=n_done,
            message=diverged or f"filtered {n_done} samples; mean NIS {mean_nis:.3g} (expected {ny})",
            warnings=notes, info=info)
        if self.adequacy:
            # innovation whiteness per output (each innovation over its predicted std) and the
            # mean NIS in its band: failures are model-adequacy warnings (study column `flagged`)
            from aeframe.inference.diagnostics import adequacy
            s_diag = np.diagonal(S[sl], axis1=1, axis2=2)
            adequacy(result, weights=1.0 / np.where(s_diag > 0, s_diag, np.inf),
                     estimator_checks=[nis_check], stacklevel=4)
        if ident is not None:       # unidentifiable: std inf, flagged; estimates on a bound
            ident_.finish(result, ident, ident_.at_bounds(result.theta, lo, hi), names)
        return result


# -- the two filters --------------------------------------------------------------------------


class ExtendedKalman(_AugmentedKalman):
    __doc__ = ("Extended Kalman filter (filterpy ``ExtendedKalmanFilter``, public ``predict``/"
               "``update``) on the parameter-augmented state; exact mean propagation and "
               "transition Jacobian (or RK4), analytic measurement Jacobian.\n\n"
               + (_AugmentedKalman.__doc__ or "").split("\n", 2)[2])

    def _run(self, sys, z0, P0, Q, R, data, lo, hi, keep):
        return run_ekf(sys, z0, P0, Q, R, data, lo, hi, keep)


class UnscentedKalman(_AugmentedKalman):
    __doc__ = ("Unscented Kalman filter (filterpy ``UnscentedKalmanFilter`` with "
               "``MerweScaledSigmaPoints``) on the parameter-augmented state; every sigma point "
               "is propagated exactly with its own parameters (one batched matrix exponential).\n\n"
               + (_AugmentedKalman.__doc__ or "").split("\n", 2)[2]
               + """
    alpha, beta, kappa
        Merwe's scaled sigma-point parameters (default 1, 2, 0: all weights positive, spread
        :math:`\\sqrt{L}\\sigma` with :math:`L` the augmented dimension).
""")

    def __init__(self, propagation: str = "expm", parameter_noise: Any = 0.0,
                 state_noise: Any = 0.0, measurement_noise: Any = None, initial_std: Any = 0.5,
                 initial_state: str = "measured", initial_state_std: Any = None,
                 biases: Any = "auto", bias_std: Any = None, smoother: bool = False,
                 noise_passes: int | None = None, noise_method: str = "auto",
                 noise_floor: Any = 0.1, jacobian_tol: float = 1e-3, adequacy: bool = True,
                 covariance: str = "auto", refine: int = 3, alpha: float = 1.0,
                 beta: float = 2.0, kappa: float = 0.0) -> None:
        super().__init__(propagation, parameter_noise, state_noise, measurement_noise,
                         initial_std, initial_state, initial_state_std, biases, bias_std, smoother,
                         noise_passes, noise_method, noise_floor, jacobian_tol, adequacy,
                         covariance, refine)
        self.alpha = alpha
        self.beta = beta
        self.kappa = kappa

    def _run(self, sys, z0, P0, Q, R, data, lo, hi, keep):
        L = sys.L
        if not (self.alpha > 0 and self.alpha**2 * (L + self.kappa) > 0):
            raise InputError("sigma-point parameters give a non-positive spread",
                             field="ukf.alpha", fix="use alpha > 0 and kappa > -L")
        return run_ukf(sys, z0, P0, Q, R, data, lo, hi, keep, self.alpha, self.beta, self.kappa)

