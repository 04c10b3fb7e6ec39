r"""The parameter covariance of a Kalman filter's estimate, honest under correlated innovations.

The augmented filter's own covariance of the parameters is a white bound. Here: the
innovations of the filter with the parameters held at the estimate and their sensitivities
(:func:`innovation_sensitivities`, every parameter set of the central differences in one
batched pass; linear models through the exact discretization, nonlinear ones through the
extended filter of their RK4 step), the white, Morelli-Klein coloured and Newey-West covariances
on them (:func:`innovation_covariances`), and the refinement of a finished pass to the optimum of
its prediction-error criterion with the covariances there (:func:`parameter_covariances`).
docs/uncertainty.md, "Kalman filters: an honest parameter std".
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..core.data import TimeSeriesData
from . import identifiability as ident_
from .augmented import AugmentedSystem
from .augmented_nonlinear import NonlinearAugmentedModel
from .filters import FilterPass
from .results import invert_information, std_of, time_covariances
from .statistics import symmetric

__all__ = ["innovation_covariances", "innovation_sensitivities", "parameter_covariances"]


def innovation_sensitivities(sys: AugmentedSystem, theta: np.ndarray, step: np.ndarray,
                             z0: np.ndarray, P0: np.ndarray, Q: np.ndarray, R: np.ndarray,
                             data: TimeSeriesData, n_samples: int | None = None
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Innovations of the filter with the parameters held at ``theta``, their covariances and
    their parameter sensitivities :math:`\psi_n = \partial\nu_n/\partial\theta`.

    With the parameters constant the augmented filter is a linear Kalman filter of the model
    states and biases (exact discretization of :meth:`AugmentedModel.step_matrices`, the same
    initial distribution, process and measurement noise): the prediction-error form of the
    estimate, whose innovations are what the parameters were fitted to. The sensitivities are
    central differences over ``theta +- step_k e_k``; all ``2k + 1`` filters run in one
    batched pass over the record (stacked ``(2k + 1, m, m)`` covariances), so the cost is that
    of one vectorized filter. The filter is smooth in ``theta`` (no clipping, no switching), so
    the difference error is of order ``step^2``: with steps of 1e-3 of the white std the
    sensitivities are exact to rounding for every purpose here.

    Parameters
    ----------
    sys
        The augmented model (its state, parameter and bias layout).
    theta, step
        Parameters ``(k,)`` and the difference step of each.
    z0, P0, Q, R
        Initial augmented mean and covariance, discrete process noise ``(L, L)`` (its state and
        bias block is used) and measurement-noise covariance.
    data, n_samples
        The record and how many of its samples (default all).

    Returns
    -------
    (innov, S, psi)
        ``(N, n_y)`` innovations and ``(N, n_y, n_y)`` covariances at ``theta``, and
        ``(N, n_y, k)`` sensitivities.
    """
    if isinstance(sys, NonlinearAugmentedModel):
        return _nonlinear_innovation_sensitivities(sys, theta, step, z0, P0, Q, R, data,
                                                   n_samples)
    k = sys.k
    TH = theta + np.concatenate((np.zeros((1, k)), np.diag(step), -np.diag(step)))
    _, _, C, D = sys.matrices(TH)
    mats = [sys.step_matrices(th) for th in TH]
    Ph = np.array([a for a, _ in mats])
    Gh = np.array([b for _, b in mats])
    if sys.hold == "zoh":
        Phi, G0, G1 = Ph, Gh, np.zeros_like(Gh)
    else:                              # two half steps, as AugmentedModel.step_map
        Phi, G0, G1 = Ph @ Ph, Ph @ Gh, Gh
    u = data.inputs[:n_samples]
    Du = np.einsum("bij,nj->nbi", D, u)
    # the input terms of every step at once: (N - 1, B, n_s)
    Gu = np.einsum("bij,nj->nbi", G0, u[:-1]) + np.einsum("bij,nj->nbi", G1, u[1:])

    def measure(n: int, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.einsum("bij,bj->bi", C, X) + Du[n], C

    def predict(n: int, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.einsum("bij,bj->bi", Phi, X) + Gu[n], Phi

    return _fixed_parameter_filters(sys, step, z0, P0, Q, R, data, n_samples, measure, predict)


def _nonlinear_innovation_sensitivities(sys: NonlinearAugmentedModel, theta: np.ndarray,
                                        step: np.ndarray, z0: np.ndarray, P0: np.ndarray,
                                        Q: np.ndarray, R: np.ndarray, data: TimeSeriesData,
                                        n_samples: int | None
                                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`innovation_sensitivities` of a nonlinear model: with the parameters held the
    filter is the extended Kalman filter of the model states and biases (the model's RK4 step
    and its exact step Jacobian, the model's ``h`` and its Jacobian), all ``2k + 1`` parameter
    sets in one batched pass. Smooth in ``theta`` (the linearization points move smoothly with
    it), so the central differences are as good as the linear filter's. For the ``ukf`` this is
    the extended filter's prediction-error criterion, not the unscented one's (the two agree to
    the second order terms the sigma points add)."""
    k = sys.k
    TH = theta + np.concatenate((np.zeros((1, k)), np.diag(step), -np.diag(step)))
    p = sys.values(TH)
    u, oi = data.inputs[:n_samples], sys.out_idx

    def measure(n: int, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        uu = np.broadcast_to(u[n], (X.shape[0], u.shape[1]))
        t = sys._time(n)
        return (sys.model.evaluate("h", X, uu, p, t)[:, oi],
                sys.model.jacobian("h", X, uu, p, t)[0][:, oi])

    def predict(n: int, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xn, Fx, _ = sys.sim.step(X, p, n, jacobian=True)
        assert Fx is not None
        return xn, Fx

    return _fixed_parameter_filters(sys, step, z0, P0, Q, R, data, n_samples, measure, predict)


def _fixed_parameter_filters(sys: AugmentedSystem, step: np.ndarray, z0: np.ndarray,
                             P0: np.ndarray, Q: np.ndarray, R: np.ndarray,
                             data: TimeSeriesData, n_samples: int | None, measure: Any,
                             predict: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``2k + 1`` Kalman filters of the model states and biases (parameters held at the
    rows of ``theta +- step``) in one batched pass, and the central differences of their
    innovations. ``measure(n, X)`` gives the predicted measurement of the states ``X`` (B, n_s)
    at sample ``n`` and its Jacobian (B, n_y, n_s); ``predict(n, X)`` the states one step on
    and the transition (B, n_s, n_s) -- the linear model's exact discretization or the
    nonlinear model's RK4 step and its Jacobian; the bias states are constant."""
    ns, k, ny = sys.ns, sys.k, sys.ny
    sel = np.r_[np.arange(ns), np.arange(ns + k, sys.L)]
    nb = sel.size - ns
    nB = 2 * k + 1
    y = data.outputs[:n_samples]
    N = y.shape[0]
    x = np.repeat(z0[sel][None], nB, axis=0)
    P = np.repeat(P0[np.ix_(sel, sel)][None], nB, axis=0)
    Qm = Q[np.ix_(sel, sel)]
    innov = np.empty((nB, N, ny))
    S_all = np.empty((N, ny, ny))
    for n in range(N):
        yp, Hx = measure(n, np.ascontiguousarray(x[:, :ns]))
        HP = Hx @ P[:, :ns, :]                                   # (B, ny, m)
        if nb:
            yp = yp + x[:, ns:]
            HP = HP + P[:, ns:, :]
        S = HP[:, :, :ns] @ np.swapaxes(Hx, 1, 2) + R
        if nb:
            S = S + HP[:, :, ns:]
        S = symmetric(S)
        e = y[n] - yp
        innov[:, n] = e
        S_all[n] = S[0]
        Kt = np.linalg.solve(S, HP)                              # K^T, (B, ny, m)
        x = x + np.einsum("bji,bj->bi", Kt, e)
        P = symmetric(P - np.swapaxes(HP, 1, 2) @ Kt)
        if n < N - 1:
            xn, F = predict(n, np.ascontiguousarray(x[:, :ns]))
            x[:, :ns] = xn
            P[:, :ns, :] = F @ P[:, :ns, :]
            P[:, :, :ns] = P[:, :, :ns] @ np.swapaxes(F, 1, 2)
            P = P + Qm
    psi = np.moveaxis((innov[1:k + 1] - innov[k + 1:]) / (2.0 * step[:, None, None]), 0, -1)
    return innov[0], S_all, psi


def innovation_covariances(psi: np.ndarray, innov: np.ndarray, S: np.ndarray,
                           names: Sequence[str], lower: np.ndarray, upper: np.ndarray, *,
                           kind: str, max_lag: Any = "auto") -> dict[str, Any]:
    r"""White, Morelli-Klein coloured and Newey-West covariances of a Kalman filter's parameter
    estimate from its innovations (the prediction-error form of the estimate).

    With the parameters held constant the filter's innovations :math:`\nu_n(\theta)` are the
    prediction errors whose weighted sum of squares :math:`\sum_n\nu_n^TS_n^{-1}\nu_n` the
    filter's parameters minimize (recursively); with :math:`\psi_n = \partial\nu_n/\partial
    \theta` (:func:`innovation_sensitivities`) the information is
    :math:`M = \sum_n\psi_n^TS_n^{-1}\psi_n` (the filter's white bound without its prior) and
    :func:`~aeframe.estimation.results.time_covariances` gives the coloured form
    :math:`M^{-1}\sum_{i,j}G_i^T\hat C(i-j)G_j M^{-1}` with :math:`G_n = S_n^{-1}\psi_n` and
    :math:`\hat C` the innovations' own autocovariance (corrected for what the fit removed
    from them, :func:`aeframe.inference.covariance.fitted_autocovariance_bias`): honest when
    the innovations are correlated (turbulence or model error the filter's noise does not
    describe) *and* when their level is not what :math:`S_n` says (the meat carries the
    measured level), and close to :math:`M^{-1}` for white innovations of the predicted size
    (within 10 %, measured). The initial state and biases are estimated by the
    filter itself, so their uncertainty is in :math:`\psi` (profiled out). Identifiability:
    :func:`aeframe.estimation.identifiability.analyse` on :math:`M`.

    Parameters
    ----------
    psi, innov, S
        ``(N, n_y, k)`` sensitivities, ``(N, n_y)`` innovations and ``(N, n_y, n_y)``
        covariances at the estimate.
    names, lower, upper
        The parameters and their bounds.
    kind
        ``"coloured"`` or ``"sandwich"`` (also computed).
    max_lag
        As :func:`time_covariances`.

    Returns
    -------
    dict
        ``covs`` (``"white"``, ``"coloured"`` and, with ``kind="sandwich"``, ``"sandwich"``),
        ``lag`` (the truncation), ``ident`` and ``step``: the Gauss-Newton step from the
        estimate to the prediction-error optimum, :math:`-M^{-1}\sum_n\psi_n^TS_n^{-1}\nu_n`
        (small against the std when the one filter pass ended where the innovations say).
    """
    G = np.linalg.solve(S, psi)
    M = symmetric(np.einsum("nak,nal->kl", psi, G))
    ident = ident_.analyse(M, names, lower, upper)
    Minv = (invert_information(M)[0] if ident.all
            else ident_.restricted_inverse(M, ident.identifiable))
    ny = innov.shape[1]
    exact = bool(np.sqrt(np.mean(innov**2)) <= 1e-10 * max(float(np.sqrt(np.mean(
        np.einsum("nii->n", S)))), 1e-300))
    covs, lag = time_covariances(Minv, [G], [innov], [innov], [np.arange(ny)], kind=kind,
                                 max_lag=max_lag, at_floor=exact, sandwich=kind == "sandwich",
                                 sensitivities=[psi])
    step = -Minv @ np.einsum("nak,na->k", G, innov)
    if not ident.all:
        covs = {c: ident_.with_unidentified(v, ident) for c, v in covs.items()}
        step[~ident.identifiable] = 0.0
    return {"covs": covs, "lag": lag, "ident": ident, "step": step, "information": M}


def _gauss_newton_step(psi: np.ndarray, nu: np.ndarray, S: np.ndarray, keep: np.ndarray
                       ) -> np.ndarray:
    r""":math:`-M^{-1}\sum_n\psi_n^TS_n^{-1}\nu_n` over the identifiable parameters."""
    G = np.linalg.solve(S, psi)
    M = symmetric(np.einsum("nak,nal->kl", psi, G))
    return -ident_.restricted_inverse(M, keep) @ np.einsum("nak,na->k", G, nu)


def parameter_covariances(sys: AugmentedSystem, run: FilterPass, data: TimeSeriesData,
                          setup: tuple, lower: np.ndarray, upper: np.ndarray, kind: str,
                          notes: list[str], refine: int = 0
                          ) -> tuple[str, np.ndarray, dict[str, np.ndarray], dict[str, Any], Any]:
    r"""The parameter estimate of a finished pass and its covariances: the filter's own final
    covariance (``"filter"``, a white bound) and, unless ``kind`` is ``"filter"``, the coloured
    (and sandwich) forms of :func:`innovation_covariances` on the
    innovations of :func:`innovation_sensitivities`.

    One filter pass ends near, not at, the optimum of the prediction-error criterion
    :math:`\sum_n\nu_n^TS_n^{-1}\nu_n` of its own innovations (its early steps linearize at
    the start values): measured on turbulent simulations, its estimate is 0.3-1 std away and
    scatters up to 10 % more than that optimum. With ``refine`` > 0 up to that many Gauss-Newton
    steps of the criterion (each one batched pass, clipped to the bounds) move it there, until a
    step is below 0.01 of the std; the coloured covariance is that of the point reached. A
    first step over 3 std (a filter far from converged, or a strongly nonlinear criterion) is
    not taken, and said.

    Parameters
    ----------
    sys, run, data
        The augmented model, the pass and the record.
    setup
        ``(z0, P0, Q, R)`` of the pass.
    lower, upper
        Parameter bounds.
    kind
        ``"coloured"``, ``"sandwich"`` or ``"filter"``.
    notes
        Warnings, appended to.
    refine
        Maximum Gauss-Newton steps (0: the filter's own estimate).

    Returns
    -------
    (kind_used, theta, covs, info, ident)
        The kind reported, the estimate, the covariances by kind, ``info`` entries (the
        information bound, the truncation lag, the filter's own estimate ``theta_filter``, the
        largest Gauss-Newton step at each point evaluated, ``refinement_steps``, and the step
        left at the estimate per parameter, ``prediction_error_step``, both in std) and the
        identifiability answer (``None`` with the filter's covariance).
    """
    k, n = sys.k, run.n_done
    theta, Pf = run.zs[n - 1, sys.ns:sys.ns + k].copy(), symmetric(run.Pth[n - 1])
    covs: dict[str, np.ndarray] = {"filter": Pf}
    if kind == "filter" or not k:
        return "filter", theta, covs, {}, None
    sd = std_of(Pf)
    h = np.where(np.isfinite(sd) & (sd > 0), 1e-3 * sd, 1e-6 * np.maximum(np.abs(theta), 1))
    names, steps = sys.model.free_names, []
    z0, P0, Q, R = setup
    info: dict[str, Any] = {"theta_filter": theta.copy()}
    out: dict[str, Any] = {}
    for it in range(refine + 1):
        nu, S, psi = innovation_sensitivities(sys, theta, h, z0, P0, Q, R, data, n)
        if not out:             # the honest std at the filter's estimate scales every step
            out = innovation_covariances(psi, nu, S, names, lower, upper, kind=kind)
            sig = std_of(out["covs"][kind if kind in out["covs"] else "white"])
            step = out["step"]
        else:
            step = _gauss_newton_step(psi, nu, S, out["ident"].identifiable)
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = np.nan_to_num(step / np.where(sig > 0, sig, np.inf))
        steps.append(float(np.max(np.abs(rel), initial=0.0)))
        if it == refine or steps[-1] < 0.01:
            break
        if it == 0 and steps[-1] > 3:
            notes.append(f"the filter's estimate is {steps[-1]:.3g} std from the optimum of its "
                         "own innovations (one Gauss-Newton step): not refined; the filter has "
                         "not converged, or the criterion is strongly nonlinear there")
            break
        theta = np.clip(theta + step, lower, upper)
    if it:                      # the covariances at the point reached
        out = innovation_covariances(psi, nu, S, names, lower, upper, kind=kind)
    covs.update({c: v for c, v in out["covs"].items() if c != "white"})
    used = kind if kind in covs else "filter"
    # steps: the largest Gauss-Newton step (in std) at each point evaluated; the last one, per
    # parameter, is the distance left at the reported estimate
    info.update({"covariance_information": out["covs"]["white"], **out["lag"],
                 "refinement_steps": steps, "prediction_error_step": rel})
    return used, theta, covs, info, out["ident"]
