"""One extended- or unscented-Kalman pass over a record through filterpy's public interface.

``ExtendedKalmanFilter.predict(u)`` / ``update(z, HJacobian, Hx, args, hx_args)`` with the
filter's ``F``, ``B``, ``Q``, ``R`` attributes set per step, ``UnscentedKalmanFilter(fx=...,
hx=..., points=MerweScaledSigmaPoints)`` with ``predict()`` / ``update(z)``. Log-likelihood and
NIS are computed from the public innovation ``y`` and its covariance ``S`` of every step
(:func:`aeframe.estimation.statistics.innovation_statistics`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..core.data import TimeSeriesData
from ..core.errors import ModelError
from .augmented import AugmentedSystem
from .statistics import innovation_statistics, scaled_solve, symmetric

__all__ = ["FilterPass", "run_ekf", "run_ukf"]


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
