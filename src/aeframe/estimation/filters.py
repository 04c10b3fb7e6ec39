"""One extended- or unscented-Kalman pass over a record through filterpy's public interface.

``ExtendedKalmanFilter.predict(u)`` / ``update(z, HJacobian, Hx, args, hx_args)`` with the
filter's ``F``, ``B``, ``Q``, ``R`` attributes set per step, ``UnscentedKalmanFilter(fx=...,
hx=..., points=MerweScaledSigmaPoints)`` with ``predict()`` / ``update(z)``. Log-likelihood and
NIS are computed from the public innovation ``y`` and its covariance ``S`` of every step
(:func:`aeframe.estimation.statistics.innovation_statistics`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..core.data import TimeSeriesData
from ..core.errors import ModelError
from . import identifiability as ident_
from .augmented import AugmentedModel, AugmentedSystem
from .results import invert_information, std_of, time_covariances
from .statistics import innovation_statistics, scaled_solve, symmetric

__all__ = ["FilterPass", "innovation_covariances", "innovation_sensitivities",
           "parameter_covariances", "run_ekf", "run_ukf"]


class FilterPass:
    """Storage and bookkeeping of one filter pass over a record."""

    def __init__(self, N: int, L: int, ns: int, k: int, ny: int, keep: bool) -> None:
        self.zs = np.empty((N, L))
        self.Pdiag = np.empty((N, L))
        self.Pth = np.empty((N, k, k))
        self.innov = np.empty((N, ny))
        self.S = np.empty((N, ny, ny))
        self.keep = keep
        # the per-step covariances and transitions only for the smoother (empty otherwise)
        nk, nk1 = (N, max(N - 1, 0)) if keep else (0, 0)
        self.Pf: np.ndarray = np.empty((nk, L, L))
        self.F: np.ndarray = np.empty((nk1, L, L))
        self.d: np.ndarray = np.zeros((nk1, L))
        self.Qs: np.ndarray | None = None
        self.n_clipped = 0
        self.ns = ns
        self.bounds: tuple[np.ndarray, np.ndarray] | None = None
        self.diverged = ""
        self.n_done = 0
        self.nis: np.ndarray = np.zeros(0)
        self.logdet: np.ndarray = np.zeros(0)
        self.loglik = -math.inf

    def histories(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Time, state, parameter and innovation histories (and std) of the completed steps."""
        n, ns, k = self.n_done, self.ns, self.Pth.shape[1]
        sd = np.sqrt(np.clip(self.Pdiag[:n], 0, None))
        return {"t": t[:n], "theta_history": self.zs[:n, ns:ns + k],
                "theta_std_history": sd[:, ns:ns + k], "state_history": self.zs[:n, :ns],
                "state_std_history": sd[:, :ns], "innovations": self.innov[:n],
                "innovation_std": np.sqrt(np.clip(np.diagonal(self.S[:n], axis1=1, axis2=2),
                                                  0, None))}

    def finish(self, t: np.ndarray) -> FilterPass:
        """Innovation statistics of the completed steps (batched); a step whose innovation
        covariance is not positive definite ends the pass there."""
        n = self.n_done
        finite = np.isfinite(self.zs[:n]).all(axis=1) & np.isfinite(self.Pdiag[:n]).all(axis=1)
        if not finite.all():
            n = self.n_done = int(np.argmin(finite))
            self.diverged = f"non-finite state or covariance at t = {t[n]:g} s"
        nis, logdet, n_valid = innovation_statistics(self.innov[:n], self.S[:n])
        if n_valid < n:
            self.diverged = self.diverged or (f"innovation covariance not positive definite at "
                                              f"t = {t[n_valid]:g} s")
            n = self.n_done = n_valid
        self.nis, self.logdet = nis[:n], logdet[:n]
        k = self.Pth.shape[1]
        if k and self.bounds is not None:
            self.n_clipped = _count_on_bounds(self.zs[:n, self.ns:self.ns + k], *self.bounds)
        m = self.innov.shape[1]
        self.loglik = (-0.5 * float(np.sum(self.nis) + np.sum(self.logdet)
                                    + n * m * math.log(2 * math.pi)) if n else -math.inf)
        return self


def _clip_theta(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
    """Clip ``x`` (a view of the filter's parameters, or its whole state with infinite bounds
    outside them) to its bounds in place (the two ufuncs: ``np.clip``'s wrapper costs more than
    the clipping)."""
    np.maximum(x, lo, out=x)
    np.minimum(x, hi, out=x)


def _count_on_bounds(theta: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> int:
    """Steps at which a parameter sat on a bound (where the clipping put it)."""
    if theta.size == 0:
        return 0
    return int(np.count_nonzero(np.any((theta == lo) | (theta == hi), axis=1)))


def run_ekf(sys: AugmentedSystem, z0: np.ndarray, P0: np.ndarray, Q: np.ndarray, R: np.ndarray,
            data: TimeSeriesData, lo: np.ndarray, hi: np.ndarray, keep: bool = False) -> FilterPass:
    """One extended-Kalman pass over the record with filterpy's ``ExtendedKalmanFilter``.

    ``predict()`` with ``F`` the transition Jacobian gives the extended filter's covariance
    prediction ``F P F^T + Q``; its linear mean ``F z`` is then replaced by the exact
    propagation in the filter's public state ``x`` (and ``x_prior``), which the next
    ``update()`` starts from: filterpy's public interface. (Carrying the difference as a
    control input ``B u = z_next - F z`` is the same mean to rounding, at two more products
    per step.) With ``keep`` that difference is stored for the smoother.

    Parameters
    ----------
    sys
        The augmented model.
    z0, P0
        Initial augmented state and covariance.
    Q, R
        Discrete process-noise and measurement-noise covariances.
    data
        The record (outputs in ``sys``'s measured order).
    lo, hi
        Parameter bounds (the state's parameters are clipped to them after each update).
    keep
        Keep every filtered covariance and transition (for the smoother).

    Returns
    -------
    FilterPass
        Histories, innovations and their covariances, NIS, log-likelihood, divergence message.
    """
    from filterpy.kalman import ExtendedKalmanFilter

    y, u, t = data.outputs, data.inputs, data.t
    N, ny = y.shape
    ns, k, L = sys.ns, sys.k, sys.L
    run = FilterPass(N, L, ns, k, ny, keep)
    run.bounds = (lo, hi)
    f = ExtendedKalmanFilter(dim_x=L, dim_z=ny)
    f.x = z0[:, None].copy()
    f.P = P0.copy()
    f.Q = Q
    f.R = R
    Y = list(y[:, :, None])           # the measurement columns as views, made once
    # filterpy's update() asks for the Jacobian, then the prediction, at the same prior (its
    # `self.x`, the same array object, not modified in between): one evaluation serves both,
    # keyed on that object and the sample (whose input is u[i]); held, so its id is not reused;
    # a call at any other state is evaluated afresh
    last: list = [None, -1, None]

    def hj(x: np.ndarray, uu: np.ndarray, i: int) -> np.ndarray:
        Hm, last[2] = sys.measure(x, uu, i)
        last[0], last[1] = x, i
        return Hm

    def hx(x: np.ndarray, uu: np.ndarray, i: int) -> np.ndarray:
        if last[0] is x and last[1] == i:
            return last[2]
        return sys.h(x, uu, i)[:, None]

    thk = slice(ns, ns + k)
    F_buf = np.eye(L)                # F reused from step to step when no smoother keeps it
    # the bounds as columns of the whole state (the model states and biases unbounded): one
    # clipping of the contiguous state instead of a strided view of it
    LO = np.full((L, 1), -np.inf)
    HI = np.full((L, 1), np.inf)
    LO[thk, 0], HI[thk, 0] = lo, hi
    urows = list(u)                  # the input rows as views, made once
    # filterpy's update() binds new arrays to x, P, y and S (and nothing writes into them after
    # the clipping below): the histories keep references, stacked once after the loop
    xs: list[np.ndarray] = []
    Ps: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    Ss: list[np.ndarray] = []
    n = 0
    for n in range(N):
        un = urows[n]
        try:
            f.update(Y[n], hj, hx, args=(un, n), hx_args=(un, n))
        except ModelError:
            raise   # a nonlinear model's f/h: the simulator's named error
        except (np.linalg.LinAlgError, ValueError) as exc:
            run.diverged = f"filter failed at t = {t[n]:g} s ({exc})"
            break
        x = f.x
        if k:
            _clip_theta(x, LO, HI)
        xs.append(x)
        Ps.append(f.P)
        ys.append(f.y)
        Ss.append(f.S)
        if n < N - 1:
            try:
                xn, F = sys.propagate_states(x[:, 0], un, urows[n + 1],
                                             F_out=None if keep else F_buf, n=n)
            except ModelError:
                raise   # a nonlinear model's f/h: the simulator's named error
            except (np.linalg.LinAlgError, ValueError) as exc:
                run.diverged = f"prediction failed at t = {t[n]:g} s ({exc})"
                break
            f.F = F
            f.predict()
            if keep:
                run.F[n] = F
                run.d[n, :ns] = xn - f.x[:ns, 0]
            f.x[:ns, 0] = xn                      # the exact mean (see above)
            f.x_prior[:ns, 0] = xn
    run.n_done = n + 1 if not run.diverged else n
    m = len(xs)
    if m:
        run.zs[:m] = np.array(xs)[:, :, 0]
        Pst = np.array(Ps)
        run.Pdiag[:m] = Pst.diagonal(axis1=1, axis2=2)
        run.Pth[:m] = Pst[:, thk, thk]
        run.innov[:m] = np.array(ys)[:, :, 0]
        run.S[:m] = np.array(Ss)
        if keep:
            run.Pf[:m] = Pst
    if keep:
        run.Qs = Q
    return run.finish(t)


class _PointMap:
    """``fx``/``hx`` for filterpy's ``UnscentedKalmanFilter``, which calls them once per sigma
    point in a Python loop. The smallest wrapper that keeps filterpy's public ``predict()`` /
    ``update()``: before each call the sigma points are mapped in one vectorized call
    (:meth:`prepare`; one batched matrix exponential for all of them), and each of filterpy's
    calls returns its row. A point that was not prepared (its bytes differ from the prepared
    point's) is mapped on its own, so the callable is correct for any caller."""

    def __init__(self, single) -> None:
        self.single = single
        self.rows: list[np.ndarray] = []
        self.keys: list[bytes] = []
        self.index: dict[bytes, int] = {}
        self.args: tuple = ()
        self.i = 0

    def prepare(self, pts: np.ndarray, out: np.ndarray, *args: Any) -> None:
        self.rows, self.args, self.i = list(out), args, 0
        self.keys = [np.ascontiguousarray(p, dtype=float).tobytes() for p in pts]
        self.index = {}

    def __call__(self, s: np.ndarray, *_: Any, **__: Any) -> np.ndarray:
        i = self.i
        self.i = i + 1
        key = s.tobytes() if s.dtype == np.float64 else np.asarray(s, dtype=float).tobytes()
        if i < len(self.keys) and key == self.keys[i]:      # filterpy's order: the usual case
            return self.rows[i]
        if not self.index:
            self.index = {k: j for j, k in enumerate(self.keys)}
        j = self.index.get(key)
        return self.rows[j] if j is not None else self.single(s, *self.args)


class _CachedPoints:
    """``MerweScaledSigmaPoints`` that remembers its last ``sigma_points(x, P)``: the batched
    propagation needs the sigma points filterpy's ``predict()`` draws from the same ``x, P``, and
    Cholesky factorizing twice per step is the unscented filter's largest cost after its loops.
    Everything else is the wrapped object's (``Wm``, ``Wc``, ``num_sigmas``)."""

    def __init__(self, points: Any) -> None:
        self.points = points
        self.Wm, self.Wc = points.Wm, points.Wc
        self._last: tuple = (None, None, None)

    def num_sigmas(self) -> int:
        return self.points.num_sigmas()

    def sigma_points(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        lx, lP, sig = self._last
        if lx is not None and np.array_equal(x, lx) and np.array_equal(P, lP):
            return sig.copy()
        sig = self._merwe(x, P)
        self._last = (np.array(x, copy=True), np.array(P, copy=True), sig)
        return sig.copy()

    def _merwe(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """``MerweScaledSigmaPoints.sigma_points`` with its loop over the ``2n`` points as two
        array operations: the same factor (the object's own ``sqrt``) and the same elementwise
        subtractions, so the same bits (falls back to the object's method for a custom
        ``subtract`` or a non-vector ``x``)."""
        pt = self.points
        x = np.asarray(x)
        n = pt.n
        if pt.subtract is not np.subtract or x.size != n:
            return pt.sigma_points(x, P)
        lambda_ = pt.alpha**2 * (n + pt.kappa) - n
        U = pt.sqrt((lambda_ + n) * np.asarray(P))
        sig = np.empty((2 * n + 1, n))
        sig[0] = x.ravel()
        np.subtract(x.ravel(), -U, out=sig[1:n + 1])
        np.subtract(x.ravel(), U, out=sig[n + 1:])
        return sig


def run_ukf(sys: AugmentedSystem, z0: np.ndarray, P0: np.ndarray, Q: np.ndarray, R: np.ndarray,
            data: TimeSeriesData, lo: np.ndarray, hi: np.ndarray, keep: bool = False,
            alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0) -> FilterPass:
    """One unscented-Kalman pass with filterpy's ``UnscentedKalmanFilter`` and
    ``MerweScaledSigmaPoints`` (``predict()``/``update(z)`` with ``fx``/``hx``).

    Parameters are those of :func:`run_ekf`, and ``alpha, beta, kappa`` of the sigma points.
    With ``keep`` the statistical linearization of every prediction is kept for the smoother
    (see :func:`rts_smooth`).
    """
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    y, u, t = data.outputs, data.inputs, data.t
    N, ny = y.shape
    ns, k, L = sys.ns, sys.k, sys.L
    run = FilterPass(N, L, ns, k, ny, keep)
    run.bounds = (lo, hi)
    pts = _CachedPoints(MerweScaledSigmaPoints(L, alpha=alpha, beta=beta, kappa=kappa))
    fmap = _PointMap(lambda s, u0, u1, i: sys.propagate_batch(s[None], u0, u1, i)[0])
    hmap = _PointMap(lambda s, uu, i: sys.h_batch(s[None], uu, i)[0])
    f = UnscentedKalmanFilter(dim_x=L, dim_z=ny, dt=sys.dt, hx=hmap, fx=fmap, points=pts)
    f.x, f.P, f.R = z0.copy(), P0.copy(), R
    # filterpy's update() uses the sigma points of its last predict(): a first predict through
    # the identity without noise gives those of the initial distribution
    f.Q = np.zeros((L, L))
    f.predict(fx=lambda s, dt: s)
    f.x, f.P = z0.copy(), P0.copy()
    f.Q = Q
    Wc = pts.Wc
    thk = slice(ns, ns + k)
    Qs = np.empty((max(N - 1, 0) if keep else 0, L, L))
    if keep:
        run.Qs = Qs
    n = 0
    for n in range(N):
        try:
            hmap.prepare(f.sigmas_f, sys.h_batch(f.sigmas_f, u[n], n), u[n], n)
            f.update(y[n])
        except ModelError:
            raise   # a nonlinear model's f/h: the simulator's named error
        except (np.linalg.LinAlgError, ValueError) as exc:
            run.diverged = f"filter failed at t = {t[n]:g} s ({exc})"
            break
        f.P = symmetric(f.P)
        x, P = f.x, f.P
        if k:
            _clip_theta(x[thk], lo, hi)
        if not (math.isfinite(float(np.trace(P))) and np.isfinite(x).all()):
            run.diverged = f"non-finite state or covariance at t = {t[n]:g} s"
            break
        run.zs[n] = x
        run.Pdiag[n] = P.diagonal()
        run.Pth[n] = P[thk, thk]
        run.innov[n] = f.y
        run.S[n] = f.S
        if keep:
            run.Pf[n] = P
        if n < N - 1:
            try:
                sig = pts.sigma_points(x, P)
                prop = sys.propagate_batch(sig, u[n], u[n + 1], n)
                fmap.prepare(sig, prop, u[n], u[n + 1], n)
                x_prev, P_prev = x.copy(), P
                f.predict()
            except ModelError:
                raise   # a nonlinear model's f/h: the simulator's named error
            except (np.linalg.LinAlgError, ValueError) as exc:
                run.diverged = f"prediction failed at t = {t[n]:g} s ({exc})"
                break
            f.P = symmetric(f.P)
            if keep:
                # statistical linearization F = C^T P^-1 (C: sigma-point cross covariance);
                # with Q_n = P_pred - F P F^T filterpy's linear smoother is the unscented one
                C = ((sig - x_prev) * Wc[:, None]).T @ (prop - f.x)
                Fn = scaled_solve(P_prev, C).T
                run.F[n] = Fn
                run.d[n] = f.x - Fn @ x_prev
                Qs[n] = symmetric(f.P - Fn @ P_prev @ Fn.T)
    run.n_done = n + 1 if not run.diverged else n
    return run.finish(t)


def innovation_sensitivities(sys: AugmentedModel, theta: np.ndarray, step: np.ndarray,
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
    ns, k, ny = sys.ns, sys.k, sys.ny
    sel = np.r_[np.arange(ns), np.arange(ns + k, sys.L)]
    m = sel.size
    TH = theta + np.concatenate((np.zeros((1, k)), np.diag(step), -np.diag(step)))
    nB = TH.shape[0]
    _, _, C, D = sys.matrices(TH)
    mats = [sys.step_matrices(th) for th in TH]
    Ph = np.array([a for a, _ in mats])
    Gh = np.array([b for _, b in mats])
    if sys.hold == "zoh":
        Phi, G0, G1 = Ph, Gh, np.zeros_like(Gh)
    else:                              # two half steps, as AugmentedModel.step_map
        Phi, G0, G1 = Ph @ Ph, Ph @ Gh, Gh
    y, u = data.outputs[:n_samples], data.inputs[:n_samples]
    N = y.shape[0]
    x = np.repeat(z0[sel][None], nB, axis=0)
    P = np.repeat(P0[np.ix_(sel, sel)][None], nB, axis=0)
    Qm = Q[np.ix_(sel, sel)]
    nb = m - ns
    innov = np.empty((nB, N, ny))
    S_all = np.empty((N, ny, ny))
    Ct = np.swapaxes(C, 1, 2)
    Du = np.einsum("bij,nj->nbi", D, u)
    # the input terms of every step at once: (N - 1, B, n_s)
    Gu = np.einsum("bij,nj->nbi", G0, u[:-1]) + np.einsum("bij,nj->nbi", G1, u[1:])
    for n in range(N):
        yp = np.einsum("bij,bj->bi", C, x[:, :ns]) + Du[n]
        HP = C @ P[:, :ns, :]                                   # (B, ny, m)
        if nb:
            yp += x[:, ns:]
            HP += P[:, ns:, :]
        S = HP[:, :, :ns] @ Ct + R
        if nb:
            S += HP[:, :, ns:]
        S = symmetric(S)
        e = y[n] - yp
        innov[:, n] = e
        S_all[n] = S[0]
        Kt = np.linalg.solve(S, HP)                             # K^T, (B, ny, m)
        x = x + np.einsum("bji,bj->bi", Kt, e)
        P = symmetric(P - np.swapaxes(HP, 1, 2) @ Kt)
        if n < N - 1:
            x[:, :ns] = np.einsum("bij,bj->bi", Phi, x[:, :ns]) + Gu[n]
            P[:, :ns, :] = Phi @ P[:, :ns, :]
            P[:, :, :ns] = P[:, :, :ns] @ np.swapaxes(Phi, 1, 2)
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
    if not isinstance(sys, AugmentedModel):
        # the sensitivity pass is the linear filter at fixed parameters (step matrices); a
        # nonlinear model's is not built yet: say so rather than report a bound as honest
        notes.append(f"{kind} parameter covariance not available for a nonlinear model's filter; "
                     "the filter's own (white) covariance is reported, typically 0.2-0.4x the "
                     "scatter on recorded data -- use td-mle's coloured bounds")
        return "filter", theta, covs, {}, None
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
