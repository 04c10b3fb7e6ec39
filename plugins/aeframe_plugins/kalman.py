r"""Kalman-filter estimators on the parameter-augmented state: ``ekf`` and ``ukf`` (filterpy).

The free parameters :math:`\theta` (and optionally constant output biases :math:`b`) are
appended to the model's state, :math:`z = [x;\ \theta;\ b]`, with

.. math::

    \dot x = A(\theta)x + B(\theta)u,\quad \dot\theta = w_\theta,\quad \dot b = 0,\qquad
    y_n = C(\theta)x_n + D(\theta)u_n + b + v_n,

which is nonlinear (bilinear) in :math:`z`. Both filters share everything but the filter itself:
the augmented model, the input hold, the initial state and covariance, the noise settings, the
loop, the statistics, the optional Rauch-Tung-Striebel smoothing pass and the result.

Propagation (``propagation="expm"``, default) is exact for the state: over one sample interval
:math:`\theta` is constant, so :math:`x` obeys a linear ODE solved by the matrix exponential of
the current linearization. For the extended filter one exponential of

.. math::

    h\begin{bmatrix} A & G & B \\ 0 & 0 & 0 \\ 0 & 0 & 0 \end{bmatrix},\qquad
    G = \sum_k \left(\frac{\partial A}{\partial\theta_k}x + \frac{\partial B}{\partial\theta_k}u
    \right)e_k^T

gives the transition :math:`\Phi`, the input matrix :math:`\Gamma` and the state-transition
Jacobian's parameter block :math:`\Psi` (the exact discretization of the current linearization)
at once; with the default mid-interval hold (the input sample :math:`u_n` acts from
:math:`t_n - h` to :math:`t_n + h`, :math:`h = \Delta t/2`) two half steps carry
:math:`u_n` then :math:`u_{n+1}` and the Jacobian is the square of the half-step block matrix. The
unscented filter propagates every sigma point with its own exact
:math:`\Phi_h(\theta_i), \Gamma_h(\theta_i)` (one batched exponential).
``propagation="rk4"`` uses a classical Runge-Kutta step per hold interval instead, with the exact
Jacobian of that step. The model's analytic derivatives
(:meth:`aeframe.core.model.Model.statespace_jacobian`) give :math:`G` and the measurement Jacobian
:math:`[C,\ \sum_k (\partial C/\partial\theta_k\,x + \partial D/\partial\theta_k\,u)e_k^T,\ I]`.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import scipy.linalg

from aeframe.core.data import TimeSeriesData, values_by_name
from aeframe.core.errors import DataError, EstimationWarning, InputError
from aeframe.core.estimator import Estimator, require_model
from aeframe.core.model import Model
from aeframe.core.priors import LogNormal, Normal, Uniform
from aeframe.core.result import EstimationResult

PROPAGATIONS = ("expm", "rk4")


# ---------------------------------------------------------------------------------------------
# data and the augmented model
# ---------------------------------------------------------------------------------------------


def as_time_data(data: Any, model: Model) -> tuple[TimeSeriesData, list[int]]:
    """The record with its outputs matched to the model's by name; returns ``(data, out_idx)``
    with ``out_idx[j]`` the model output of data column ``j``."""
    if not isinstance(data, TimeSeriesData):
        raise DataError(f"got {type(data).__name__}; the Kalman filters need time histories",
                        field="data", fix="load data with simulated-time or flight-file")
    src = str(data.metadata.get("source", "data"))
    outs = [n for n in data.output_names if n in model.output_names]
    if not outs:
        raise DataError(f"the data's outputs {data.output_names} share none with the model's "
                        f"{model.output_names}", source=src, field="output_names",
                        fix="name the channels alpha, q and/or a_z")
    # never drop a channel silently (it may be the one seeing the modes); a recorded channel the
    # model takes as a measured input (V, theta) is used, not dropped
    unmatched = [n for n in data.output_names
                 if n not in model.output_names and n not in model.input_names]
    if unmatched:
        raise DataError(f"data channel(s) {unmatched} are not outputs of the model "
                        f"{model.output_names}", source=src, field="output_names",
                        fix="rename them to the model's names, or select the shared channels on "
                            "purpose with data.select_outputs([...])")
    extra = [n for n in data.input_names if n not in model.input_names]
    if extra:
        raise DataError(f"data inputs {data.input_names} differ from model inputs "
                        f"{model.input_names}", source=src, field="input_names",
                        fix="name the input channel(s) as the model does")
    data = data.with_model_inputs(model.input_names, model.constant_inputs)
    delays = model.input_delays()
    if np.any(np.asarray(delays) != 0) or any(p in model.free_names
                                               for p in model.delay_parameters().values()):
        raise InputError("the Kalman filters do not model input delays", field="delays",
                         fix="fix the delay_<input> parameters at 0 or use a time-domain "
                             "output-error estimator")
    if outs != list(data.output_names):
        data = data.select_outputs(outs)
    return data, [model.output_names.index(n) for n in outs]


def expm_small(M: np.ndarray, degree: int = 12, norm: float | None = None) -> np.ndarray:
    r"""Matrix exponential of a small matrix (or a stack) by scaling and squaring of the Taylor
    series: :math:`X = M/2^s` with :math:`\|X\|_1 \le 1/2`, degree 12 (truncation
    :math:`\le 2^{-13}/13! \approx 2\times10^{-14}` relative), then :math:`s` squarings.

    For the 10-20-state matrices of a filter step this is plain BLAS matrix products; on a
    machine shared by several processes it avoids the per-call overhead of the general
    ``scipy.linalg.expm`` (Pade with LU solves), with the same accuracy for these norms.
    """
    M = np.asarray(M, dtype=float)
    # for block-triangular [[X, W], [0, 0]] the series converges as that of X: callers may pass
    # the norm of X alone (the powers are [[X^j, X^(j-1) W], [0, 0]])
    nrm = float(np.max(np.sum(np.abs(M), axis=-2))) if norm is None else float(norm)
    s = max(0, int(np.ceil(np.log2(nrm / 0.5)))) if nrm > 0.5 else 0
    X = M / 2.0**s if s else M
    n = M.shape[-1]
    eye = np.eye(n)
    # Paterson-Stockmeyer in X^3: sum_j X^j/j! = sum_i (X^3)^i (c_3i I + c_3i+1 X + c_3i+2 X^2)
    X2 = X @ X
    X3 = X2 @ X
    c = [1.0 / math.factorial(j) for j in range(degree + 1)] + [0.0, 0.0]
    top = degree // 3
    E = c[3 * top] * eye + c[3 * top + 1] * X + c[3 * top + 2] * X2
    for i in range(top - 1, -1, -1):
        E = X3 @ E + (c[3 * i] * eye + c[3 * i + 1] * X + c[3 * i + 2] * X2)
    for _ in range(s):
        E = E @ E
    return E


class AugmentedModel:
    """The parameter-augmented system of a :class:`~aeframe.core.model.Model` for one record.

    State ``z = [x (n_s), theta (n_p), b (n_b)]``; every method takes and returns plain arrays.
    Affine models (all rigid derivatives are) use ``A(theta) = A_0 + sum_k dA_k (theta_k -
    theta_0k)`` with the constant derivatives; others re-assemble at every call.
    """

    def __init__(self, model: Model, out_idx: list[int], hold: str, dt: float, n_bias: int,
                 propagation: str) -> None:
        self.model = model
        self.theta0 = np.asarray(model.theta0, dtype=float)
        ss = model.statespace()
        self.state_names = list(ss.state_names) or [f"x{i}" for i in range(ss.A.shape[0])]
        self.out_idx = np.asarray(out_idx, dtype=int)
        self.ns = ss.A.shape[0]
        self.nu = ss.B.shape[1]
        self.k = self.theta0.size
        self.nb = n_bias
        self.L = self.ns + self.k + self.nb
        self.dt = float(dt)
        self.hold = hold
        self.propagation = propagation
        A0, B0, C0, D0 = (m[0] for m in model.statespace_batch(self.theta0[None]))
        self.base = (A0, B0, C0[self.out_idx], D0[self.out_idx])
        jac = model.statespace_jacobian(self.theta0)
        self.affine = True
        if self.k:
            probe = self.theta0 + 1e-3 * (np.abs(self.theta0) + 1.0)
            lo, hi = model.parameters.bounds
            jac1 = model.statespace_jacobian(np.clip(probe, lo, hi))
            self.affine = all(np.allclose(a, b, rtol=1e-9, atol=1e-12 * (np.max(np.abs(a)) + 1e-300))
                              for a, b in zip(jac, jac1, strict=True))
        self.jac = (jac[0], jac[1], jac[2][:, self.out_idx], jac[3][:, self.out_idx])
        # affine evaluation as one matrix product: flat(A, B, C, D) = flat0 + d @ flat_jac
        sizes = [m.size for m in self.base]
        ends = np.cumsum(sizes)
        self._slices = [(int(e - n), int(e), m.shape) for e, n, m in zip(ends, sizes, self.base,
                                                                         strict=True)]
        self._flat_base = np.concatenate([m.ravel() for m in self.base])
        self._flat_jac = (np.concatenate([m.reshape(self.k, -1) for m in self.jac], axis=1)
                          if self.k else np.zeros((0, self._flat_base.size)))
        self._last: tuple = (None, None)

    # -- pieces of z -----------------------------------------------------------------------------
    def split(self, z: np.ndarray):
        return z[..., :self.ns], z[..., self.ns:self.ns + self.k], z[..., self.ns + self.k:]

    def matrices(self, theta: np.ndarray):
        """``A, B, C, D`` (measured outputs only) for one ``(k,)`` or a batch ``(b, k)`` of theta."""
        theta = np.asarray(theta, dtype=float)
        if theta.ndim == 1:
            key = theta.tobytes()
            if key == self._last[0]:          # h, H and the next step often share one theta
                return self._last[1]
        if self.affine:
            d = theta - self.theta0
            flat = self._flat_base + d @ self._flat_jac
            out = tuple(flat[..., a:b].reshape(d.shape[:-1] + shp) for a, b, shp in self._slices)
        else:
            A, B, C, D = self.model.statespace_batch(np.atleast_2d(theta))
            out = (A, B, C[:, self.out_idx], D[:, self.out_idx])
            if theta.ndim == 1:
                out = tuple(m[0] for m in out)
        if theta.ndim == 1:
            self._last = (key, out)
        return out

    def derivatives(self, theta: np.ndarray):
        if self.affine:
            return self.jac
        dA, dB, dC, dD = self.model.statespace_jacobian(theta)
        return dA, dB, dC[:, self.out_idx], dD[:, self.out_idx]

    # -- measurement -------------------------------------------------------------------------
    def h(self, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        x, th, b = self.split(z)
        _, _, C, D = self.matrices(th)
        y = C @ x + D @ u
        return y + b if self.nb else y

    def H(self, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        x, th, _ = self.split(z)
        _, _, C, _ = self.matrices(th)
        _, _, dC, dD = self.derivatives(th)
        out = np.zeros((C.shape[0], self.L))
        out[:, :self.ns] = C
        if self.k:
            out[:, self.ns:self.ns + self.k] = (np.einsum("kij,j->ik", dC, x)
                                                + np.einsum("kij,j->ik", dD, u))
        if self.nb:
            out[:, self.ns + self.k:] = np.eye(self.nb)
        return out

    def h_batch(self, Z: np.ndarray, u: np.ndarray) -> np.ndarray:
        X, TH, Bs = self.split(Z)
        _, _, C, D = self.matrices(TH)
        y = np.einsum("sij,sj->si", C, X) + np.einsum("sij,j->si", D, u)
        return y + Bs if self.nb else y

    # -- propagation ---------------------------------------------------------------------------
    def _intervals(self, u0: np.ndarray, u1: np.ndarray) -> list[tuple[float, np.ndarray]]:
        if self.hold == "zoh":
            return [(self.dt, u0)]
        return [(0.5 * self.dt, u0), (0.5 * self.dt, u1)]

    def _G(self, x: np.ndarray, u: np.ndarray, theta: np.ndarray) -> np.ndarray:
        dA, dB, _, _ = self.derivatives(theta)
        return np.einsum("kij,j->ik", dA, x) + np.einsum("kij,j->ik", dB, u)

    def propagate(self, z: np.ndarray, u0: np.ndarray, u1: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Mean propagation over one sample interval and the transition Jacobian ``F``."""
        x, th, _ = self.split(z)
        A, B, _, _ = self.matrices(th)
        ns, k = self.ns, self.k
        F = np.eye(self.L)
        if self.propagation == "expm":
            steps = self._intervals(u0, u1)
            h = steps[0][0]
            ubar = np.asarray(sum(s[1] for s in steps) / len(steps))
            M = np.zeros((ns + k + self.nu, ns + k + self.nu))
            M[:ns, :ns] = A * h
            if k:
                M[:ns, ns:ns + k] = self._G(x, ubar, th) * h
            M[:ns, ns + k:] = B * h
            E = expm_small(M, norm=h * float(np.max(np.sum(np.abs(A), axis=0))))
            Phi, Psi, Gam = E[:ns, :ns], E[:ns, ns:ns + k], E[:ns, ns + k:]
            xn = x
            for _, uu in steps:
                xn = Phi @ xn + Gam @ uu
            if len(steps) == 1:
                F[:ns, :ns], F[:ns, ns:ns + k] = Phi, Psi
            else:                                   # square of the half-step block matrix
                F[:ns, :ns], F[:ns, ns:ns + k] = Phi @ Phi, Phi @ Psi + Psi
        else:
            xn = x
            for h, uu in self._intervals(u0, u1):
                xn, Fs = self._rk4(xn, uu, th, A, B, h)
                F = Fs @ F
        zn = z.copy()
        zn[:ns] = xn
        return zn, F

    def _rk4(self, x, u, th, A, B, h):
        """One RK4 step of x' = A x + B u (theta fixed) and its exact Jacobian w.r.t. [x, theta]."""
        ns, k = self.ns, self.k
        dx0 = np.zeros((ns, self.L))
        dx0[:, :ns] = np.eye(ns)
        ks, dks = [], []
        xi, dxi = x, dx0
        for c in (0.5, 0.5, 1.0, None):
            ki = A @ xi + B @ u
            dki = A @ dxi
            if k:
                dki[:, ns:ns + k] += self._G(xi, u, th)
            ks.append(ki)
            dks.append(dki)
            if c is not None:
                xi, dxi = x + c * h * ki, dx0 + c * h * dki
        xn = x + h / 6 * (ks[0] + 2 * ks[1] + 2 * ks[2] + ks[3])
        F = np.eye(self.L)
        F[:ns] = dx0 + h / 6 * (dks[0] + 2 * dks[1] + 2 * dks[2] + dks[3])
        return xn, F

    def propagate_batch(self, Z: np.ndarray, u0: np.ndarray, u1: np.ndarray) -> np.ndarray:
        """Exact propagation of every row of ``Z`` (sigma points) with its own parameters."""
        X, TH, _ = self.split(Z)
        A, B, _, _ = self.matrices(TH)
        ns = self.ns
        steps = self._intervals(u0, u1)
        Zn = Z.copy()
        if self.propagation == "expm":
            h = steps[0][0]
            M = np.zeros((Z.shape[0], ns + self.nu, ns + self.nu))
            M[:, :ns, :ns] = A * h
            M[:, :ns, ns:] = B * h
            E = expm_small(M, norm=h * float(np.max(np.sum(np.abs(A), axis=-2))))
            Phi, Gam = E[:, :ns, :ns], E[:, :ns, ns:]
            Xn = X
            for _, uu in steps:
                Xn = np.einsum("sij,sj->si", Phi, Xn) + Gam @ uu
        else:
            Xn = X
            for h, uu in steps:
                def f(Xs, uu=uu):
                    return np.einsum("sij,sj->si", A, Xs) + B @ uu
                k1 = f(Xn)
                k2 = f(Xn + 0.5 * h * k1)
                k3 = f(Xn + 0.5 * h * k2)
                k4 = f(Xn + h * k3)
                Xn = Xn + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        Zn[:, :ns] = Xn
        return Zn


# ---------------------------------------------------------------------------------------------
# settings helpers
# ---------------------------------------------------------------------------------------------


def prior_variance(prior: Any, value: float, relative: float) -> float:
    """Variance for the initial covariance: from a proper prior, else ``(relative * |value|)^2``
    (floored at ``relative * 0.1`` for values near zero)."""
    if isinstance(prior, Normal):
        return float(prior.std) ** 2
    if isinstance(prior, LogNormal):
        s2 = float(prior.sigma) ** 2
        return float(prior.median) ** 2 * math.exp(s2) * math.expm1(s2)
    if isinstance(prior, Uniform):
        return (float(prior.upper) - float(prior.lower)) ** 2 / 12.0
    if prior is not None:                      # any other proper prior: its sample variance
        draws = prior.sample(np.random.default_rng(0), 20000)
        return float(np.var(draws))
    return (relative * max(abs(value), 0.1)) ** 2


def difference_noise_std(y: np.ndarray) -> np.ndarray:
    r"""Robust per-channel white-noise level from third differences,
    :math:`1.4826\,\mathrm{median}|\Delta^3 y| / \sqrt{20}` (smooth signal content cancels;
    white noise has :math:`\mathrm{Var}\,\Delta^3 v = 20\sigma^2`)."""
    d3 = np.diff(y, n=3, axis=0)
    s = 1.4826 * np.median(np.abs(d3), axis=0) / math.sqrt(20.0)
    scale = np.std(y, axis=0)
    return np.maximum(s, 1e-6 * np.where(scale > 0, scale, 1.0))


def chi2_quantile(p: float, dof: float) -> float:
    """Chi-square quantile (``scipy.special`` only; ``scipy.stats`` is slow to import)."""
    from scipy.special import gammaincinv
    return float(2.0 * gammaincinv(0.5 * dof, p))


def _sym(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)


def _scaled_solve(P: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``P^-1 b`` for a covariance whose diagonal spans many orders of magnitude (unit-diagonal
    scaling; Cholesky, or a least-squares solve for near-singular directions)."""
    d = np.sqrt(np.clip(np.diag(P), 1e-300, None))
    dd = d[:, None] if b.ndim == 2 else d
    Pn = P / np.outer(d, d)
    try:
        sol = scipy.linalg.cho_solve(scipy.linalg.cho_factor(Pn), b / dd)
    except np.linalg.LinAlgError:
        sol = np.linalg.lstsq(Pn, b / dd, rcond=1e-13)[0]
    return sol / dd


def _nees_batch(e: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``e_n^T P_n^-1 e_n`` for stacks ``(N, k)``, ``(N, k, k)``, each P scaled to unit diagonal."""
    d = np.sqrt(np.clip(np.diagonal(P, axis1=1, axis2=2), 1e-300, None))
    Pn = P / (d[:, :, None] * d[:, None, :])
    en = e / d
    return np.einsum("nk,nk->n", en, np.linalg.solve(Pn, en[..., None])[..., 0])


# ---------------------------------------------------------------------------------------------
# the shared estimator
# ---------------------------------------------------------------------------------------------


class _AugmentedKalman(Estimator):
    r"""Shared code of :class:`ExtendedKalman` and :class:`UnscentedKalman`.

    Parameters
    ----------
    propagation
        ``"expm"`` (exact discretization, default) or ``"rk4"``.
    parameter_noise
        Random-walk intensity of the parameters, :math:`\sigma^2` per second (scalar, per
        parameter, or dict by name); default 0 (constant parameters).
    state_noise
        Process-noise intensity on the model states (continuous PSD, per second; scalar, per
        state, or dict by state name); default 0 (the model is taken as exact). Give it for
        turbulence or model mismatch.
    measurement_noise
        Sensor noise std per measured output (scalar, array or dict by output name). Default: the
        record's ``noise_std`` if it has one, else a robust third-difference estimate from the
        data (:func:`difference_noise_std`). ``"estimate"``: start there and re-run the filter,
        matching the innovation covariance (:math:`R_{jj} = \overline{\nu_j^2} -
        \overline{(HP^-H^T)_{jj}}`) until it settles (at most ``noise_passes`` passes): the
        filter counterpart of fd-mle's noise relaxation, for records whose residuals are
        dominated by model error rather than sensor noise.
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
        Estimate a constant bias on every measured output (augmented states).
    bias_std
        Initial bias std (scalar or dict); default each channel's standard deviation.
    smoother
        Run a Rauch-Tung-Striebel pass; smoothed histories go into ``info``.
    noise_passes
        Maximum filter passes with ``measurement_noise="estimate"``.
    """

    accepts = ("TimeSeriesData",)

    def __init__(self, propagation: str = "expm", parameter_noise: Any = 0.0,
                 state_noise: Any = 0.0, measurement_noise: Any = None, initial_std: Any = 0.5,
                 initial_state: str = "measured", initial_state_std: Any = None,
                 biases: bool = False, bias_std: Any = None, smoother: bool = False,
                 noise_passes: int = 6) -> None:
        self.propagation = propagation
        self.parameter_noise = parameter_noise
        self.state_noise = state_noise
        self.measurement_noise = measurement_noise
        self.initial_std = initial_std
        self.initial_state = initial_state
        self.initial_state_std = initial_state_std
        self.biases = biases
        self.bias_std = bias_std
        self.smoother = smoother
        self.noise_passes = noise_passes

    # -- filter-specific hooks -------------------------------------------------------------------
    def _make_filter(self, sys: AugmentedModel, z0, P0, Q, R):
        raise NotImplementedError

    def _update(self, f, y: np.ndarray, u: np.ndarray) -> None:
        raise NotImplementedError

    def _predict(self, f, u0: np.ndarray, u1: np.ndarray) -> np.ndarray:
        """Predict to the next sample; return the smoother cross covariance ``C_k``."""
        raise NotImplementedError

    @staticmethod
    def _state(f) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(f.x, dtype=float).reshape(-1), np.asarray(f.P, dtype=float)

    @staticmethod
    def _set_state(f, z: np.ndarray, P: np.ndarray) -> None:
        f.x = z.reshape(f.x.shape)
        f.P = P

    def _pass(self, sys: AugmentedModel, z0, P0, Q, R, data, lo, hi, keep_full: bool
              ) -> dict[str, Any]:
        """One filter pass over the record."""
        y, u = data.outputs, data.inputs
        N, ny = y.shape
        ns, k, L = sys.ns, sys.k, sys.L
        f = self._make_filter(sys, z0, P0, Q, R)
        zs = np.empty((N, L))
        Pdiag = np.empty((N, L))
        Pth = np.empty((N, k, k))
        innov = np.empty((N, ny))
        s_diag = np.empty((N, ny))
        nis = np.empty(N)
        loglik = 0.0
        nf = N if keep_full else 0      # the per-step covariances only when asked for
        Ps_f, zs_p, Ps_p, Cs = (np.empty((nf, L, L)), np.empty((nf, L)), np.empty((nf, L, L)),
                                np.empty((nf, L, L)))
        n_clipped = 0
        diverged = ""
        log2pi = ny * math.log(2 * math.pi)
        for n in range(N):
            if keep_full:
                zp_, Pp_ = self._state(f)
                zs_p[n], Ps_p[n] = zp_, Pp_
            try:
                self._update(f, y[n], u[n])
            except (np.linalg.LinAlgError, ValueError) as exc:
                diverged = f"filter failed at t = {data.t[n]:g} s ({exc})"
                break
            z, P = self._state(f)
            P = _sym(P)
            th = z[ns:ns + k]
            if k and (np.any(th < lo) or np.any(th > hi)):
                z[ns:ns + k] = np.clip(th, lo, hi)
                n_clipped += 1
            self._set_state(f, z, P)
            if not (np.all(np.isfinite(z)) and np.all(np.isfinite(P))):
                diverged = f"non-finite state or covariance at t = {data.t[n]:g} s"
                break
            nu = np.asarray(f.y, dtype=float).reshape(-1)
            S = np.asarray(f.S, dtype=float)
            zs[n], Pdiag[n], Pth[n] = z, np.diag(P), P[ns:ns + k, ns:ns + k]
            innov[n], s_diag[n] = nu, np.diag(S)
            sign, logdet = np.linalg.slogdet(S)
            if sign <= 0:
                diverged = f"innovation covariance not positive definite at t = {data.t[n]:g} s"
                break
            nis[n] = float(nu @ np.linalg.solve(S, nu))
            loglik -= 0.5 * (nis[n] + logdet + log2pi)
            if keep_full:
                Ps_f[n] = P
            if n < N - 1:
                try:
                    C = self._predict(f, u[n], u[n + 1])
                except (np.linalg.LinAlgError, ValueError) as exc:
                    diverged = f"prediction failed at t = {data.t[n]:g} s ({exc})"
                    break
                if keep_full:
                    Cs[n] = C
        n_done = n + 1 if not diverged else n
        return {"zs": zs, "Pdiag": Pdiag, "Pth": Pth, "innov": innov, "s_diag": s_diag,
                "nis": nis, "loglik": loglik, **{k: v if keep_full else None for k, v in (
                    ("Ps_f", Ps_f), ("zs_p", zs_p), ("Ps_p", Ps_p), ("Cs", Cs))},
                "n_clipped": n_clipped, "diverged": diverged, "n_done": n_done}

    # -- setup -----------------------------------------------------------------------------------
    def check_settings(self) -> None:
        self._check()

    def _check(self) -> None:
        if self.propagation not in PROPAGATIONS:
            raise InputError(f"unknown propagation {self.propagation!r}",
                             field=f"{self.name or 'kalman'}.propagation",
                             fix=f"use one of {PROPAGATIONS}")
        if self.initial_state not in ("measured", "zero"):
            raise InputError(f"unknown initial_state {self.initial_state!r}",
                             field=f"{self.name or 'kalman'}.initial_state",
                             fix="use 'measured' or 'zero'")

    def fit(self, model: Model, data: Any) -> EstimationResult:
        """Filter the record through the parameter-augmented model; the final filtered parameters
        and their covariance are the estimate."""
        model = require_model(model, self.name or "kalman")
        self._check()
        data, out_idx = as_time_data(data, model)
        hold = str(data.metadata.get("input_hold", "none"))
        if hold not in ("zoh", "zoh-mid", "none"):
            hold = "none"
        prop_hold = "zoh" if hold == "zoh" else "zoh-mid"   # measured inputs: midpoint hold
        y, dt = data.outputs, data.dt
        N, ny = y.shape
        nb = ny if self.biases else 0
        sys = AugmentedModel(model, out_idx, prop_hold, dt, nb, self.propagation)
        names = model.free_names
        ns, k, L = sys.ns, sys.k, sys.L

        # measurement noise
        if isinstance(self.measurement_noise, str):
            if self.measurement_noise != "estimate":
                raise InputError(f"unknown measurement_noise {self.measurement_noise!r}",
                                 field=f"{self.name}.measurement_noise",
                                 fix="give stds, a dict by output, None or 'estimate'")
            sig = (np.broadcast_to(np.asarray(data.noise_std, dtype=float), (ny,)).copy()
                   if data.noise_std is not None else difference_noise_std(y))
            r_source = "estimated (innovation covariance matching)"
        elif self.measurement_noise is not None:
            sig = values_by_name(self.measurement_noise, list(data.output_names), np.zeros(ny),
                                 "measurement_noise")
            r_source = "settings"
        elif data.noise_std is not None:
            sig = np.broadcast_to(np.asarray(data.noise_std, dtype=float), (ny,)).copy()
            r_source = "data"
        else:
            sig = difference_noise_std(y)
            r_source = "third differences"
        if np.any(~np.isfinite(sig)) or np.any(sig <= 0):
            raise InputError("measurement noise std must be finite and > 0",
                             field=f"{self.name}.measurement_noise", fix="give positive values")

        # initial state and covariance
        z0 = np.zeros(L)
        z0[ns:ns + k] = sys.theta0
        x_std = np.full(ns, 1e-6)
        measured_state = {}
        for j, o in enumerate(data.output_names):
            if o in sys.state_names:
                i = sys.state_names.index(o)
                measured_state[i] = j
                x_std[i] = sig[j]
        if self.initial_state == "measured":
            for i, j in measured_state.items():
                z0[i] = y[0, j]
        x_std = values_by_name(self.initial_state_std, sys.state_names, x_std, "initial_state_std")
        params = [model.parameters[n] for n in names]
        if isinstance(self.initial_std, dict):
            th_std = values_by_name(self.initial_std, names, np.zeros(k), "initial_std")
            for i, p in enumerate(params):
                if p.name not in self.initial_std:
                    th_std[i] = math.sqrt(prior_variance(p.prior, p.value, 0.5))
        else:
            rel = float(self.initial_std)
            th_std = np.array([math.sqrt(prior_variance(p.prior, p.value, rel)) for p in params])
        # the model's own measurement biases (bias_<output>): a zero start has no scale of its
        # own, so without a prior or a given std they start with the channel's std (as the
        # filter's `biases` do)
        given = self.initial_std if isinstance(self.initial_std, dict) else {}
        started_biased = []
        for j, o in enumerate(data.output_names):
            kb = names.index(f"bias_{o}") if f"bias_{o}" in names else None
            if kb is None:
                continue
            if params[kb].prior is None and params[kb].name not in given:
                th_std[kb] = max(float(np.std(y[:, j])), float(sig[j]))
            if self.initial_state == "measured" and j in measured_state.values():
                started_biased.append(o)
        if started_biased:
            # measured (Monte Carlo, docs/time_domain.md): the state then starts off by the bias
            # with the sensor's std, and the parameters come out biased by several std
            warnings.warn(f"{self.name}: the first sample of {started_biased} includes the free "
                          f"bias_ parameter(s), so the 'measured' initial state starts biased; use "
                          "initial_state='zero' on a record that starts in trim, or give "
                          "initial_state_std", EstimationWarning, stacklevel=2)
        p0 = np.r_[x_std**2, th_std**2]
        if nb:
            b_std = values_by_name(self.bias_std, list(data.output_names),
                                   np.maximum(np.std(y, axis=0), sig), "bias_std")
            p0 = np.r_[p0, b_std**2]
        if np.any(~np.isfinite(p0)) or np.any(p0 <= 0):
            raise InputError("initial standard deviations must be finite and > 0",
                             field=f"{self.name}.initial_std", fix="give positive values")
        P0 = np.diag(p0)

        # process noise (discrete, intensity * dt)
        q = np.zeros(L)
        q[:ns] = values_by_name(self.state_noise, sys.state_names, np.zeros(ns), "state_noise")
        q[ns:ns + k] = values_by_name(self.parameter_noise, names, np.zeros(k), "parameter_noise")
        if np.any(q < 0) or not np.all(np.isfinite(q)):
            raise InputError("process-noise intensities must be finite and >= 0",
                             field=f"{self.name}.state_noise", fix="give non-negative values")
        Q = np.diag(q * dt)

        lo, hi = model.parameters.bounds
        truth = data.metadata.get("true_values") or {}
        th_true = (np.array([truth[n] for n in names], dtype=float)
                   if names and all(n in truth for n in names) else None)

        keep_full = bool(self.smoother)
        estimate_r = isinstance(self.measurement_noise, str) and self.measurement_noise == "estimate"
        r_history = [sig.tolist()]
        for _ in range(max(1, int(self.noise_passes)) if estimate_r else 1):
            run = self._pass(sys, z0, P0, Q, np.diag(sig**2), data, lo, hi, keep_full)
            if not estimate_r or run["diverged"] or run["n_done"] < 20:
                break
            # covariance matching: E[nu^2] = (H P- H^T)_jj + R_jj, past the initial transient
            m0 = run["n_done"] // 10
            nu2 = np.mean(run["innov"][m0:run["n_done"]] ** 2, axis=0)
            hph = np.mean(run["s_diag"][m0:run["n_done"]], axis=0) - sig**2
            new = np.sqrt(np.maximum(nu2 - hph, (1e-3 * sig) ** 2))
            converged_r = np.max(np.abs(new / sig - 1)) < 0.02
            sig = new
            r_history.append(sig.tolist())
            if converged_r:
                run = self._pass(sys, z0, P0, Q, np.diag(sig**2), data, lo, hi, keep_full)
                break
        else:
            if estimate_r:
                run = self._pass(sys, z0, P0, Q, np.diag(sig**2), data, lo, hi, keep_full)
        zs, Pdiag, Pth, innov, s_diag, nis = (run[x] for x in ("zs", "Pdiag", "Pth", "innov",
                                                                "s_diag", "nis"))
        loglik, n_clipped, diverged, n_done = (run[x] for x in ("loglik", "n_clipped", "diverged",
                                                                 "n_done"))
        Ps_f, zs_p, Ps_p, Cs = run["Ps_f"], run["zs_p"], run["Ps_p"], run["Cs"]
        notes: list[str] = []
        if diverged:
            notes.append(f"{self.name} diverged: {diverged}; results are those of the last good "
                         "sample")
        if n_done == 0:
            raise DataError(f"the filter failed on the first sample: {diverged}",
                            source=str(data.metadata.get("source", "data")), field="data",
                            fix="check units, the measurement noise and the initial covariance")
        sl = slice(0, n_done)
        z_end = zs[n_done - 1]
        cov = _sym(Pth[n_done - 1]) if k else np.zeros((0, 0))
        theta = z_end[ns:ns + k]
        mean_nis = float(np.mean(nis[sl]))
        band = [chi2_quantile(0.025, n_done * ny) / n_done, chi2_quantile(0.975, n_done * ny) / n_done]
        if mean_nis > 3 * ny or mean_nis < ny / 3:
            notes.append(f"mean NIS {mean_nis:.3g} is far from its expected {ny} (95 % band "
                         f"[{band[0]:.3g}, {band[1]:.3g}]): the noise settings or the model do not "
                         "match the data, and the covariance is not reliable")
        if n_clipped:
            notes.append(f"parameters were clipped to their bounds at {n_clipped} samples")
        for msg in notes:
            warnings.warn(msg, EstimationWarning, stacklevel=2)

        aug_names = sys.state_names + names + [f"bias_{o}" for o in data.output_names][:nb]
        info: dict[str, Any] = {
            "t": data.t[sl], "theta_history": zs[sl, ns:ns + k],
            "theta_std_history": np.sqrt(np.clip(Pdiag[sl, ns:ns + k], 0, None)),
            "state_history": zs[sl, :ns], "state_std_history": np.sqrt(np.clip(Pdiag[sl, :ns], 0,
                                                                                 None)),
            "innovations": innov[sl], "innovation_std": np.sqrt(s_diag[sl]), "nis": nis[sl],
            "mean_nis": mean_nis, "nis_band_95": band, "measurement_noise_std": sig.tolist(),
            "measurement_noise_source": r_source, "measurement_noise_history": r_history,
            "output_names": list(data.output_names),
            "augmented_names": aug_names, "input_hold": hold, "settings": self.get_params(),
            "n_samples": n_done, "affine_model": sys.affine,
        }
        if nb:
            info["biases"] = dict(zip(data.output_names, z_end[ns + k:].tolist(), strict=True))
            info["bias_std"] = dict(zip(data.output_names,
                                        np.sqrt(Pdiag[n_done - 1, ns + k:]).tolist(), strict=True))
        if th_true is not None and k:
            nees_th = _nees_batch(zs[sl, ns:ns + k] - th_true, Pth[sl])
            info["nees_theta"] = float(nees_th[-1])
            info["nees_theta_history"] = nees_th
            info["true_values"] = dict(zip(names, th_true.tolist(), strict=True))
        if keep_full and n_done > 1:
            zsm, Psm = rts_smooth(zs[sl], Ps_f[sl], zs_p[1:n_done], Ps_p[1:n_done], Cs[:n_done - 1])
            info["smoothed_state_history"] = zsm[:, :ns]
            info["smoothed_theta_history"] = zsm[:, ns:ns + k]
            info["smoothed_theta_std_history"] = np.sqrt(np.clip(
                np.diagonal(Psm, axis1=1, axis2=2)[:, ns:ns + k], 0, None))
            info["smoothed_state_std_history"] = np.sqrt(np.clip(
                np.diagonal(Psm, axis1=1, axis2=2)[:, :ns], 0, None))
        # plain lists: the result's JSON summary (to_dict/save) carries the histories as well
        info = {key: (v.tolist() if isinstance(v, np.ndarray) else v) for key, v in info.items()}
        units = model.parameters.units
        return EstimationResult(
            model_name=model.name or type(model).__name__, estimator_name=self.name or "kalman",
            parameter_names=names, theta=theta.copy(), covariance=cov,
            units={n: units[n] for n in names}, cost=float(np.sum(nis[sl])),
            log_likelihood=float(loglik), residuals=innov[sl], predicted=None,
            converged=not diverged, n_iterations=n_done,
            message=diverged or f"filtered {n_done} samples; mean NIS {mean_nis:.3g} (expected {ny})",
            warnings=notes, info=info)


def rts_smooth(zf: np.ndarray, Pf: np.ndarray, zp: np.ndarray, Pp: np.ndarray, C: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    r"""Rauch-Tung-Striebel smoother for extended and unscented filters.

    Parameters
    ----------
    zf, Pf
        Filtered means ``(N, L)`` and covariances ``(N, L, L)``.
    zp, Pp
        Predicted means and covariances of samples ``1..N-1`` (``(N-1, L)``, ``(N-1, L, L)``).
    C
        Cross covariances :math:`C_k = \mathrm{Cov}(z_k, z_{k+1} | y_{0..k})`, ``(N-1, L, L)``
        (:math:`P_k F_k^T` for the extended filter; the sigma-point cross covariance for the
        unscented one).

    Returns
    -------
    (smoothed means, smoothed covariances)
    """
    zs, Ps = zf.copy(), Pf.copy()
    for n in range(zf.shape[0] - 2, -1, -1):
        G = _scaled_solve(Pp[n], C[n].T).T
        zs[n] = zf[n] + G @ (zs[n + 1] - zp[n])
        Ps[n] = _sym(Pf[n] + G @ (Ps[n + 1] - Pp[n]) @ G.T)
    return zs, Ps


# ---------------------------------------------------------------------------------------------
# the two filters
# ---------------------------------------------------------------------------------------------


class ExtendedKalman(_AugmentedKalman):
    __doc__ = ("Extended Kalman filter (filterpy ``ExtendedKalmanFilter``) on the parameter-"
               "augmented state; propagation through an overridden ``predict_x`` (exact "
               "discretization of the current linearization, or RK4), analytic Jacobians.\n\n"
               + (_AugmentedKalman.__doc__ or "").split("\n", 2)[2])

    def _make_filter(self, sys, z0, P0, Q, R):
        from filterpy.kalman import ExtendedKalmanFilter

        class _EKF(ExtendedKalmanFilter):
            """filterpy's EKF with aeframe's propagation: ``predict_x`` sets ``x`` and ``F``."""

            x: np.ndarray
            F: np.ndarray

            def predict_x(self, u=0):
                z, self.F = sys.propagate(self.x[:, 0], *u)
                self.x = z[:, None]

        f = _EKF(dim_x=sys.L, dim_z=R.shape[0])
        f.x = z0[:, None].copy()
        f.P, f.Q, f.R = P0.copy(), Q, R
        f._sys = sys
        return f

    def _update(self, f, y, u):
        f.update(y[:, None], lambda x, uu: f._sys.H(x[:, 0], uu),
                 lambda x, uu: f._sys.h(x[:, 0], uu)[:, None], args=(u,), hx_args=(u,))

    def _predict(self, f, u0, u1):
        P = f.P.copy()
        f.predict(u=(u0, u1))
        f.P = _sym(f.P)
        return P @ f.F.T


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
                 biases: bool = False, bias_std: Any = None, smoother: bool = False,
                 noise_passes: int = 6, alpha: float = 1.0, beta: float = 2.0,
                 kappa: float = 0.0) -> None:
        super().__init__(propagation, parameter_noise, state_noise, measurement_noise,
                         initial_std, initial_state, initial_state_std, biases, bias_std, smoother,
                         noise_passes)
        self.alpha = alpha
        self.beta = beta
        self.kappa = kappa

    def _make_filter(self, sys, z0, P0, Q, R):
        from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter, unscented_transform

        class _UKF(UnscentedKalmanFilter):
            """filterpy's UKF with the sigma-point loops vectorized (same arithmetic)."""

            x: np.ndarray
            P: np.ndarray

            def compute_process_sigmas(self, dt, fx=None, **fx_args):
                sig = self.points_fn.sigma_points(self.x, self.P)
                self._sig_in = sig
                self.sigmas_f = sys.propagate_batch(sig, fx_args["u0"], fx_args["u1"])
                self._sig_out = self.sigmas_f.copy()

            def update(self, z, R=None, UT=None, hx=None, **hx_args):
                R = self.R if R is None else R
                self.sigmas_h = sys.h_batch(self.sigmas_f, hx_args["u"])
                zp, self.S = unscented_transform(self.sigmas_h, self.Wm, self.Wc, R)
                self.SI = np.linalg.inv(self.S)
                Pxz = ((self.sigmas_f - self.x) * self.Wc[:, None]).T @ (self.sigmas_h - zp)
                self.K = Pxz @ self.SI
                self.y = z - zp
                self.x = self.x + self.K @ self.y
                self.P = self.P - self.K @ self.S @ self.K.T
                self.z = np.array(z, copy=True)
                self.x_post, self.P_post = self.x.copy(), self.P.copy()
                self._log_likelihood = self._likelihood = self._mahalanobis = None

        L = sys.L
        if not (self.alpha > 0 and L + self.alpha**2 * (L + self.kappa) - L > 0):
            raise InputError("sigma-point parameters give a non-positive spread",
                             field="ukf.alpha", fix="use alpha > 0 and kappa > -L")
        pts = MerweScaledSigmaPoints(L, alpha=self.alpha, beta=self.beta, kappa=self.kappa)
        f = _UKF(dim_x=L, dim_z=R.shape[0], dt=sys.dt, points=pts,
                 fx=lambda z, dt, u0=None, u1=None: sys.propagate_batch(z[None], u0, u1)[0],
                 hx=lambda z, u=None: sys.h_batch(z[None], u)[0])
        f.x, f.P, f.Q, f.R = z0.copy(), P0.copy(), Q, R
        # the first update needs sigma points of the initial distribution
        f.sigmas_f = pts.sigma_points(f.x, f.P)
        return f

    def _update(self, f, y, u):
        f.update(y, u=u)

    def _predict(self, f, u0, u1):
        x_prev = f.x.copy()
        f.predict(u0=u0, u1=u1)        # also redraws sigmas_f from the prior, for the update
        f.P = _sym(f.P)
        return ((f._sig_in - x_prev) * f.Wc[:, None]).T @ (f._sig_out - f.x)


# ---------------------------------------------------------------------------------------------
# plots
# ---------------------------------------------------------------------------------------------


def plot_history(result: EstimationResult, true_values: dict[str, float] | None = None,
                 names: list[str] | None = None, smoothed: bool = False, ax=None,
                 reference_label: str = "true"):
    """Parameter histories of a Kalman-filter result with their ±2σ bands.

    Parameters
    ----------
    result
        From ``ekf``/``ukf``.
    true_values
        Optional reference values drawn as dashed lines (default ``info["true_values"]``).
    names
        Parameters to show (default all).
    smoothed
        Show the RTS-smoothed histories (needs ``smoother=True``).
    ax
        Existing axes array with one entry per parameter.
    reference_label
        Legend entry of the ``true_values`` lines (e.g. another estimator's result).

    Returns
    -------
    (figure, axes)
    """
    from aeframe.inference.plotting import _mpl

    plt = _mpl()
    info = result.info
    key = "smoothed_theta" if smoothed else "theta"
    if f"{key}_history" not in info:
        raise InputError("the result carries no such history", field="smoothed",
                         fix="fit with smoother=True" if smoothed else "use an ekf/ukf result")
    names = list(names or result.parameter_names)
    idx = [result.parameter_names.index(n) for n in names]
    t = np.asarray(info["t"])
    th = np.asarray(info[f"{key}_history"])[:, idx]
    sd = np.asarray(info[f"{key}_std_history"])[:, idx]
    truth = true_values if true_values is not None else info.get("true_values", {})
    if ax is None:
        ncol = 2 if len(names) > 1 else 1
        nrow = math.ceil(len(names) / ncol)
        fig, ax = plt.subplots(nrow, ncol, figsize=(5.0 * ncol, 2.2 * nrow), sharex=True,
                               squeeze=False)
    else:
        fig = np.ravel(ax)[0].figure
    axes = np.ravel(ax)
    for a, j, n in zip(axes, range(len(names)), names, strict=False):
        a.fill_between(t, th[:, j] - 2 * sd[:, j], th[:, j] + 2 * sd[:, j], alpha=0.25,
                       label="±2σ")
        a.plot(t, th[:, j], lw=1.2, label=result.estimator_name)
        if truth and n in truth:
            a.axhline(truth[n], color="k", ls="--", lw=1, label=reference_label)
        a.set_ylabel(n)
        a.grid(True, alpha=0.3)
        lo, hi = np.percentile(th[:, j], [2, 98])
        span = max(hi - lo, 4 * sd[-1, j], 1e-12)
        a.set_ylim(lo - 0.5 * span, hi + 0.5 * span)
    for a in axes[len(names):]:
        a.set_visible(False)
    for a in axes[max(0, len(names) - 2):len(names)]:
        a.set_xlabel("time, s")
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{result.estimator_name} on {result.model_name}: parameter histories")
    fig.tight_layout()
    return fig, ax


def plot_innovations(result: EstimationResult, ax=None):
    """Innovations of every measured output with their ±2σ predicted bands."""
    from aeframe.inference.plotting import _mpl

    plt = _mpl()
    info = result.info
    t, nu, sd = (np.asarray(info[k]) for k in ("t", "innovations", "innovation_std"))
    outs = info["output_names"]
    if ax is None:
        fig, ax = plt.subplots(len(outs), 1, figsize=(7, 1.8 * len(outs)), sharex=True,
                               squeeze=False)
    else:
        fig = np.ravel(ax)[0].figure
    for a, j, o in zip(np.ravel(ax), range(len(outs)), outs, strict=True):
        a.fill_between(t, -2 * sd[:, j], 2 * sd[:, j], alpha=0.25, color="C1", label="±2σ")
        a.plot(t, nu[:, j], lw=0.6, label="innovation")
        a.set_ylabel(o)
        a.grid(True, alpha=0.3)
    np.ravel(ax)[-1].set_xlabel("time, s")
    np.ravel(ax)[0].legend(fontsize=7)
    fig.tight_layout()
    return fig, ax
