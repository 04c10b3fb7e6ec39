"""The Rauch-Tung-Striebel smoother of the Kalman-filter estimators (``filterpy``'s
``rts_smoother``, for the extended filter's exact prediction and the unscented filter's
statistical linearization alike)."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ..core.errors import EstimationWarning
from .statistics import symmetric

__all__ = ["rts_smooth", "smoothed_histories"]


def rts_smooth(zf: np.ndarray, Pf: np.ndarray, F: np.ndarray, d: np.ndarray, Q: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    r"""Rauch-Tung-Striebel smoothing with ``filterpy.kalman.rts_smoother``.

    For a prediction :math:`z_{n+1|n} = F_n z_n + d_n`, :math:`P_{n+1|n} = F_n P_n F_n^T + Q_n`:
    the extended filter's exact mean is its Jacobian times the state plus the offset :math:`d_n`;
    for the unscented filter :math:`F_n = C_n^T P_n^{-1}` (its statistical linearization, with
    :math:`C_n` the sigma-point cross covariance) and :math:`Q_n = P_{n+1|n} - F_n P_n F_n^T`,
    which gives exactly the unscented RTS gain :math:`C_n P_{n+1|n}^{-1}`. filterpy's smoother
    predicts :math:`F_n z_n` without an offset, so it runs on the shifted states
    :math:`z_n - s_n` with :math:`s_{n+1} = F_n s_n + d_n`, :math:`s_0 = 0` (the smoother commutes
    with that shift), and in coordinates scaled to unit typical variance (its ``inv`` of the
    predicted covariance then sees no spread of magnitudes across states and parameters).

    Parameters
    ----------
    zf, Pf
        Filtered means ``(N, L)`` and covariances ``(N, L, L)``.
    F, d
        Transitions ``(N-1, L, L)`` and offsets ``(N-1, L)`` from sample ``n`` to ``n+1``.
    Q
        Process noise ``(L, L)`` or ``(N-1, L, L)``.

    Returns
    -------
    (smoothed means, smoothed covariances)
    """
    from filterpy.kalman import rts_smoother

    N, L = zf.shape
    if N < 2:
        return zf.copy(), Pf.copy()
    s = np.zeros((N, L))
    for n in range(N - 1):
        s[n + 1] = F[n] @ s[n] + d[n]
    diag = np.clip(np.diagonal(Pf, axis1=1, axis2=2), 1e-300, None)
    D = np.exp(0.5 * np.mean(np.log(diag), axis=0))
    DD = np.outer(D, D)
    Fs = np.empty((N, L, L))
    Fs[:-1] = F * (D[None, None, :] / D[None, :, None])
    Fs[-1] = np.eye(L)
    Qs = np.empty((N, L, L))
    Qs[:-1] = np.broadcast_to(Q, (N - 1, L, L)) / DD
    Qs[-1] = 0.0
    x, P, _, _ = rts_smoother((zf - s) / D, Pf / DD, Fs, Qs)
    return x * D + s, symmetric(P * DD)


#: how far (times the filtered states' largest magnitude) a smoothed history may stray before
#: it is declared the recursion's round-off growth rather than an estimate
BLOW_UP = 1e3


def smoothed_histories(run: Any, ns: int, k: int) -> dict[str, Any]:
    """The smoothed state and parameter histories (and std) of a kept filter pass
    (:class:`aeframe.estimation.filters.FilterPass` with ``keep``), for the result's ``info``.

    Without process noise on any augmented state the states are deterministic given the start,
    and the RTS recursion runs the dynamics backward (its gain is :math:`F^{-1}`): round-off
    grows with the inverse of the damping over the record (measured: smoothed states 1e24 where
    the filtered ones are 2.6) or the predicted covariance is singular. Then, and whenever a
    smoothed history is non-finite or strays :data:`BLOW_UP` times past the filtered one, no
    history is returned: ``{"smoother": reason}`` and an
    :class:`~aeframe.core.errors.EstimationWarning` saying what to give instead."""
    n, L = run.n_done, run.zs.shape[1]
    if run.Qs is None:
        Qs = np.zeros((L, L))
    else:
        Qs = run.Qs if run.Qs.ndim == 2 else run.Qs[:n - 1]
    fix = ("give process noise (process_noise=..., or parameter_noise=... for the parameters' "
           "histories), or take the states of td-mle's simulation at the estimate")
    reason = None
    if not np.any(Qs):
        reason = ("the smoother needs process noise: with none the RTS recursion runs the "
                  "dynamics backward and amplifies round-off")
    else:
        try:
            zsm, Psm = rts_smooth(run.zs[:n], run.Pf[:n], run.F[:n - 1], run.d[:n - 1], Qs)
        except np.linalg.LinAlgError:
            reason = "the smoother's predicted covariance is singular"
        else:
            scale = np.max(np.abs(run.zs[:n]), axis=0) + 1e-12
            if not np.all(np.isfinite(zsm)) or np.any(np.abs(zsm) > BLOW_UP * scale):
                reason = "the smoothed histories diverged (round-off growth of the RTS recursion)"
    if reason is not None:
        warnings.warn(f"no smoothed histories: {reason}; {fix}", EstimationWarning, stacklevel=3)
        return {"smoother": f"not computed: {reason}"}
    sd = np.sqrt(np.clip(np.diagonal(Psm, axis1=1, axis2=2), 0, None))
    return {"smoothed_state_history": zsm[:, :ns], "smoothed_theta_history": zsm[:, ns:ns + k],
            "smoothed_theta_std_history": sd[:, ns:ns + k],
            "smoothed_state_std_history": sd[:, :ns]}
