r"""The parameter-augmented model of a Kalman-filter estimator (one idea: the augmented system).

The free parameters :math:`\theta` (and optionally constant output biases :math:`b`) are
appended to the model's state, :math:`z = [x;\ \theta;\ b]`, with

.. math::

    \dot x = A(\theta)x + B(\theta)u + w,\quad \dot\theta = w_\theta,\quad \dot b = 0,\qquad
    y_n = C(\theta)x_n + D(\theta)u_n + b + v_n,

which is nonlinear (bilinear) in :math:`z`. :class:`AugmentedModel` evaluates it for the
filters of :mod:`aeframe.estimation.filters`: the measurement and its Jacobian, and the mean
propagation over one sample interval with its transition Jacobian.

**Propagation** (``propagation="expm"``, default) is exact for the mean: over one hold interval
:math:`h` the parameters are constant, so :math:`x` obeys a linear ODE, discretized exactly by
the one simulator's hold exponential (:func:`aeframe.lti.discrete.expm_small`: one small
exponential of :math:`h[[A, B], [0, 0]]` per step, two half steps for the mid-interval hold). The transition
Jacobian's parameter block uses the exact derivatives :math:`\partial\Phi_h/\partial\theta_k`,
:math:`\partial\Gamma_h/\partial\theta_k` (Fréchet derivatives of the exponential, from one
block-triangular exponential per parameter), evaluated at an anchor :math:`\theta^*` and
re-evaluated when :math:`h\sum_k|\theta_k-\theta_k^*|\,\|[\partial A/\partial\theta_k,\
\partial B/\partial\theta_k]\|_1` exceeds ``jacobian_tol``. ``propagation="rk4"`` uses a
classical Runge-Kutta step per hold interval instead, with the exact Jacobian of that step.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg

from ..core.data import TimeSeriesData, check_channels_used, check_excited, values_by_name
from ..core.errors import DataError, InputError
from ..core.model import Model
from ..core.nonlinear import NonlinearModel, absolute_record
from ..lti.discrete import expm_frechet_rank1, expm_small
from .augmented_nonlinear import NonlinearAugmentedModel
from .noise import prior_variance

__all__ = ["as_time_data", "AugmentedModel", "AugmentedSystem", "augmented_system",
           "PROPAGATIONS", "DISCRETIZATION_TOL", "initial_distribution"]

PROPAGATIONS = ("expm", "rk4")
#: parameter movement (``h sum_k |dtheta_k| ||[dA_k, dB_k]||_1``) up to which a filter step uses
#: the first-order expansion of the exact discretization at its anchor
#: (:meth:`AugmentedModel.step_map`; remainder about the movement squared: 5e-13)
DISCRETIZATION_TOL = 1e-4
_ONE = np.ones(1)


def as_time_data(data: Any, model: Model | NonlinearModel) -> tuple[TimeSeriesData, list[int]]:
    """The record with its outputs matched to the model's by name (absolute for a nonlinear
    model: the trim a data source removed added back).

    Parameters
    ----------
    data
        A :class:`~aeframe.core.data.TimeSeriesData` record.
    model
        The model whose outputs the record's are matched to.

    Returns
    -------
    (data, out_idx)
        The record restricted to the outputs the model has, and ``out_idx[j]`` the model output
        of data column ``j``.
    """
    if not isinstance(data, TimeSeriesData):
        raise DataError(f"got {type(data).__name__}; the Kalman filters need time histories",
                        field="data", fix="load data with simulated-time or flight-file")
    src = str(data.metadata.get("source", "data"))
    if isinstance(model, NonlinearModel):
        data = absolute_record(data)        # nonlinear equations are not offset-invariant
    outs = [n for n in data.output_names if n in model.output_names]
    if not outs:
        raise DataError(f"the data's outputs {data.output_names} share none with the model's "
                        f"{model.output_names}", source=src, field="output_names",
                        fix="name the channels alpha, q and/or a_z")
    # never drop a channel silently (it may be the one seeing the modes); a recorded channel the
    # model takes as a measured input (V, theta) is used, not dropped
    check_channels_used(data.output_names, model.output_names, model.input_names, src,
                        fix="rename them to the model's names, or select the shared channels on "
                            "purpose with data.select_outputs([...])")
    extra = [n for n in data.input_names if n not in model.input_names]
    if extra:
        raise DataError(f"data inputs {data.input_names} differ from model inputs "
                        f"{model.input_names}", source=src, field="input_names",
                        fix="name the input channel(s) as the model does")
    check_excited(data)             # a record in which nothing varies: refused, as fd-mle
    data = data.with_model_inputs(model.input_names, model.constant_inputs)
    # (a nonlinear model's input delays are its own f's, as for td-mle)
    if not isinstance(model, NonlinearModel) and (
            np.any(np.asarray(model.input_delays()) != 0)
            or any(p in model.free_names for p in model.delay_parameters().values())):
        raise InputError("the Kalman filters do not model input delays", field="delays",
                         fix="fix the delay_<input> parameters at 0 or use a time-domain "
                             "output-error estimator")
    if outs != list(data.output_names):
        data = data.select_outputs(outs)
    return data, [model.output_names.index(n) for n in outs]


class AugmentedModel:
    """The parameter-augmented system of a :class:`~aeframe.core.model.Model` for one record.

    State ``z = [x (n_s), theta (n_p), b (n_b)]``; every method takes and returns plain arrays.
    Affine models (all rigid derivatives are) use ``A(theta) = A_0 + sum_k dA_k (theta_k -
    theta_0k)`` with the constant derivatives; others re-assemble at every call.

    Parameters
    ----------
    model
        The model; its free parameters are appended to the state.
    out_idx
        Model output of each measured channel.
    hold
        ``"zoh"`` (input held over ``[t_n, t_n+1)``) or ``"zoh-mid"`` (over ``[t_n - dt/2,
        t_n + dt/2)``).
    dt
        Sample interval, s.
    n_bias
        Number of output-bias states (0 or the number of outputs).
    propagation
        ``"expm"`` or ``"rk4"``.
    jacobian_tol
        Re-evaluate the derivatives of the discretization when the parameters have moved by this
        much (in ``h * sum_k |dtheta_k| ||[dA_k, dB_k]||_1``) from where they were last evaluated;
        0 re-evaluates at every step.
    """

    def __init__(self, model: Model, out_idx: list[int], hold: str, dt: float, n_bias: int,
                 propagation: str, jacobian_tol: float = 1e-3) -> None:
        self.model = model
        self.theta0 = np.asarray(model.theta0, dtype=float)
        ss = model.statespace()
        self.state_names = list(ss.state_names) or [f"x{i}" for i in range(ss.A.shape[0])]
        self.out_idx = np.asarray(out_idx, dtype=int)
        self.ns = ss.A.shape[0]
        self.nu = ss.B.shape[1]
        self.ny = self.out_idx.size
        self.k = self.theta0.size
        self.nb = n_bias
        self.L = self.ns + self.k + self.nb
        self.dt = float(dt)
        self.hold = hold
        self.h_step = self.dt if hold == "zoh" else 0.5 * self.dt
        self.propagation = propagation
        self.jacobian_tol = float(jacobian_tol)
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
        self._flat_jac = (np.concatenate([m.reshape(self.k, m[0].size) for m in self.jac], axis=1)
                          if self.k else np.zeros((0, self._flat_base.size)))
        self._last: tuple = (None, None)
        self._cd: tuple = (None, None)
        ny, ns_, nu_, k_ = self.ny, self.ns, self.nu, self.k
        self._nc = ny * ns_
        self._flat_cd0 = np.r_[self.base[2].ravel(), self.base[3].ravel()]
        self._flat_dcd = np.concatenate([self.jac[2].reshape(k_, ny * ns_),
                                         self.jac[3].reshape(k_, ny * nu_)], axis=1)
        self._dCD2 = np.concatenate([self.jac[2].reshape(k_ * ny, ns_),
                                     self.jac[3].reshape(k_ * ny, nu_)], axis=1)
        self._H0 = np.zeros((ny, self.L))
        if self.nb:
            self._H0[:, self.L - self.nb:] = np.eye(self.nb)
        self._IL = np.eye(self.L)
        # the filter's measurement Jacobian and [C D] as one product (_measurement_product)
        self._Tm: np.ndarray | None = None
        if self.affine and k_:
            self._Tm = self._measurement_product()
        self._Tm_split = ny * self.L
        # discretization: M = h [[A, B], [0, 0]], exp(M) = [[Phi_h, Gamma_h], [0, I]], computed as
        # D exp(D^-1 M D) D^-1 with D the power-of-two balancing of M at theta_0 (an exact
        # similarity for every theta): the modal rows' large entries no longer set the norm, so
        # the series needs no squarings at these sample rates
        ns, nu, h = self.ns, self.nu, self.h_step
        m = ns + nu
        M0 = np.zeros((m, m))
        M0[:ns, :ns], M0[:ns, ns:] = A0 * h, B0 * h
        _, (scale, _) = scipy.linalg.matrix_balance(M0, permute=False, separate=True)
        self._ratio = scale[None, :] / scale[:, None]          # D^-1 M D = M * ratio
        self._Mb0 = (M0 * self._ratio).ravel()
        dMb = np.zeros((self.k, m, m))
        dMb[:, :ns, :ns], dMb[:, :ns, ns:] = jac[0] * h, jac[1] * h
        self._dMb = (dMb * self._ratio).reshape(self.k, m * m)
        # bound of the balanced state block's 1-norm: ||Mb0|| + sum_k |dtheta_k| ||dMb_k||
        blk = self._Mb0.reshape(m, m)[:ns, :ns]
        self._norm0 = float(np.max(np.sum(np.abs(blk), axis=0)))
        self._dnorm_b = (np.max(np.sum(np.abs(self._dMb.reshape(self.k, m, m)[:, :ns, :ns]), axis=1),
                                axis=1) if self.k else np.zeros(0))
        self._E: tuple = (None, None, None)
        # an affine model's derivative directions are constant: the Van Loan blocks' direction
        # part, their scaling and the movement norms are set once, not at every re-anchoring
        self._vl: tuple | None = None
        self._rank1: tuple | None = None
        if self.affine and self.k:
            self._vl = self._van_loan_parts(self._dMb.reshape(self.k, m, m))
            self._rank1 = self._row_pieces(self._dMb.reshape(self.k, m, m))
        self._anchor: np.ndarray | None = None
        self._dE: tuple[np.ndarray, np.ndarray] = (np.zeros((0, ns, ns)), np.zeros((0, ns, nu)))
        self._dnorm = np.zeros(self.k)
        self.n_jacobian_updates = 0
        self._map_anchor: np.ndarray | None = None
        self._map0 = self._mapW = self._mapWk = self._map_T = np.zeros((0, 0))
        self._T_index: tuple | None = None
        self._map_tol = min(self.jacobian_tol, DISCRETIZATION_TOL)

    def _measurement_product(self) -> np.ndarray:
        """``T`` with ``w @ T = [H.ravel(), Y.ravel()]`` for ``w = [z; u; 1]``: the measurement
        Jacobian ``H = [C | h_theta | I]`` and ``Y = [C | 0 | I | D | 0]`` (``Y w = C x + b + D
        u``), ``C, D`` affine in theta (theta_0 folded into the constant row) and
        ``h_theta = sum_k (dC_k x + dD_k u) e_k^T`` linear in ``[x; u]``."""
        ns, k, nu, ny, L, nb = self.ns, self.k, self.nu, self.ny, self.L, self.nb
        _, _, C0, D0 = self.base
        _, _, dC, dD = self.jac
        th, u = slice(ns, ns + k), slice(L, L + nu)
        C1 = C0 - np.tensordot(self.theta0, dC, 1)
        D1 = D0 - np.tensordot(self.theta0, dD, 1)
        H = np.zeros((L + nu + 1, ny, L))
        Y = np.zeros((L + nu + 1, ny, L + nu + 1))
        for M in (H, Y):
            M[-1, :, :ns] = C1
            M[th, :, :ns] = dC                                   # theta_k rows: C's slopes
            if nb:
                M[-1, :, ns + k:L] = np.eye(nb)
        Y[-1, :, u] = D1
        Y[th, :, u] = dD
        H[:ns, :, th] = dC.transpose(2, 1, 0)                   # x_j rows: h_theta's
        H[u, :, th] = dD.transpose(2, 1, 0)                     # u_j rows
        return np.concatenate((H.reshape(L + nu + 1, -1), Y.reshape(L + nu + 1, -1)), axis=1)

    # -- pieces of z -----------------------------------------------------------------------------
    def split(self, z: np.ndarray):
        """``(x, theta, b)`` views of ``z`` (last axis)."""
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
        """``dA, dB, dC, dD`` (each ``(k, ...)``) at ``theta``, measured outputs only."""
        if self.affine:
            return self.jac
        dA, dB, dC, dD = self.model.statespace_jacobian(theta)
        return dA, dB, dC[:, self.out_idx], dD[:, self.out_idx]

    # -- measurement -------------------------------------------------------------------------
    def _CD(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``C, D`` (measured outputs) at one ``theta``, cached for the step's h and H."""
        key = theta.tobytes()
        if key == self._cd[0]:
            return self._cd[1]
        if self.affine:
            flat = self._flat_cd0 + (theta - self.theta0) @ self._flat_dcd
            out = (flat[:self._nc].reshape(self.ny, self.ns), flat[self._nc:].reshape(self.ny, self.nu))
        else:
            _, _, C, D = self.matrices(theta)
            out = (C, D)
        self._cd = (key, out)
        return out

    def h(self, z: np.ndarray, u: np.ndarray, n: int = 0) -> np.ndarray:
        """Predicted measurement ``C x + D u + b`` (``n``, the sample index, is the nonlinear
        system's: a linear one is time-invariant)."""
        z = z.reshape(-1)
        ns, k = self.ns, self.k
        C, D = self._CD(z[ns:ns + k])
        y = C @ z[:ns] + D @ u
        return y + z[ns + k:] if self.nb else y

    def H(self, z: np.ndarray, u: np.ndarray, n: int = 0) -> np.ndarray:
        """Measurement Jacobian ``[C, sum_k (dC_k x + dD_k u) e_k^T, I]``."""
        z = z.reshape(-1)
        ns, k = self.ns, self.k
        th = z[ns:ns + k]
        C, _ = self._CD(th)
        out = self._H0.copy()
        out[:, :ns] = C
        if k:
            if self.affine:
                out[:, ns:ns + k] = (self._dCD2 @ np.concatenate((z[:ns], u))).reshape(k, self.ny).T
            else:
                _, _, dC, dD = self.derivatives(th)
                out[:, ns:ns + k] = (dC @ z[:ns] + dD @ u).T
        return out

    def measure(self, z: np.ndarray, u: np.ndarray, n: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`H` and :meth:`h` together (one evaluation of ``C, D`` and of the state's
        pieces): ``(H, y)``, ``y`` as a column ``(n_y, 1)``."""
        z = z.reshape(-1)
        ns, k = self.ns, self.k
        if self._Tm is not None:
            # the filter's hot path: H (contiguous, as filterpy's products want it) and
            # [C 0 I D 0] in one product, the prediction C x + b + D u in another
            w = np.concatenate((z, u, _ONE))
            out = w.dot(self._Tm)
            nh = self._Tm_split
            return (out[:nh].reshape(self.ny, self.L),
                    out[nh:].reshape(self.ny, w.size).dot(w)[:, None])
        x, th = z[:ns], z[ns:ns + k]
        out = self._H0.copy()
        C, D = self._CD(th)
        out[:, :ns] = C
        if k:
            _, _, dC, dD = self.derivatives(th)
            out[:, ns:ns + k] = (dC @ x + dD @ u).T
        y = C @ x + D @ u
        if self.nb:
            y = y + z[ns + k:]
        return out, y[:, None]

    def h_batch(self, Z: np.ndarray, u: np.ndarray, n: int = 0) -> np.ndarray:
        """:meth:`h` for every row of ``Z`` (sigma points), each with its own parameters."""
        X, TH, Bs = self.split(Z)
        _, _, C, D = self.matrices(TH)
        y = np.einsum("sij,sj->si", C, X) + np.einsum("sij,j->si", D, u)
        return y + Bs if self.nb else y

    # -- discretization --------------------------------------------------------------------------
    def _balanced(self, theta: np.ndarray) -> np.ndarray:
        """``D^-1 M(theta) D`` for one ``(k,)`` or a batch ``(b, k)`` of parameters."""
        m = self.ns + self.nu
        if self.affine:
            flat = self._Mb0 + (theta - self.theta0) @ self._dMb
            return flat.reshape(theta.shape[:-1] + (m, m))
        A, B, _, _ = self.matrices(theta)
        M = np.zeros(theta.shape[:-1] + (m, m))
        M[..., :self.ns, :self.ns] = A * self.h_step
        M[..., :self.ns, self.ns:] = B * self.h_step
        return M * self._ratio

    def step_matrices(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r"""Exact hold-interval matrices :math:`\Phi_h(\theta), \Gamma_h(\theta)`."""
        key = theta.tobytes()
        if key == self._E[0]:
            return self._E[1]
        ns = self.ns
        Mb = self._balanced(theta)
        if self.affine:
            nrm = self._norm0 + float(np.abs(theta - self.theta0) @ self._dnorm_b)
        else:
            nrm = float(np.max(np.sum(np.abs(Mb[:ns, :ns]), axis=0)))
        E = expm_small(Mb, norm=nrm)
        E = E[:ns] / self._ratio[:ns]
        out = (E[:, :ns], E[:, ns:])
        self._E = (key, out, E)
        return out

    def step_derivatives(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r""":math:`\partial\Phi_h/\partial\theta_k` and :math:`\partial\Gamma_h/\partial\theta_k`
        (``(k, n_s, n_s)``, ``(k, n_s, n_u)``) at the anchor, re-anchored at ``theta`` when it has
        moved by more than ``jacobian_tol``.

        The derivative of :math:`e^{M}` in direction :math:`E` is the upper-right block of
        :math:`\exp\begin{bmatrix}M & E\\ 0 & M\end{bmatrix}` (Van Loan); one batched
        exponential over the parameters gives all of them (in the balanced coordinates).
        """
        a = self._anchor
        if a is not None:
            moved = float(np.abs(theta - a) @ self._dnorm)
            if moved <= self.jacobian_tol and (self.jacobian_tol > 0 or moved == 0.0):
                return self._dE
        return self._derivatives_at(theta)

    def _van_loan_parts(self, dMb: np.ndarray) -> tuple:
        """For the balanced directions ``dMb`` ``(k, m, m)``: the Van Loan block template
        ``[[0, c_k dMb_k], [0, 0]]``, the unscaling of its upper-right blocks, and the movement
        norms ``||[dA_k, dB_k] h||_1``. The derivative is linear in the direction: scaled to a
        small norm (``c_k``), the block's norm is that of ``M`` and the series needs no
        squarings."""
        k, m = dMb.shape[0], dMb.shape[1]
        ns = self.ns
        dn = np.max(np.sum(np.abs(dMb), axis=1), axis=1)
        c = np.where(dn > 0, 1e-3 * max(self._norm0, 1e-3) / np.where(dn > 0, dn, 1.0), 1.0)
        blk = np.zeros((k, 2 * m, 2 * m))
        blk[:, :m, m:] = dMb * c[:, None, None]
        dM = dMb / self._ratio
        dnorm = np.max(np.sum(np.abs(dM[:, :ns]), axis=1), axis=1)
        return blk, self._ratio[:ns] * c[:, None, None], dnorm

    @staticmethod
    def _row_pieces(dirs: np.ndarray) -> tuple | None:
        """The directions ``(k, m, m)`` as sums of their nonzero rows, ``e_r v^T`` (exact): ``(U,
        V, S)`` for :func:`~aeframe.lti.discrete.expm_frechet_rank1` and the sum of pieces per
        direction (``None``: one piece each, in order); ``None`` when they are dense (more than
        four rows each on average: the Van Loan exponential is as cheap)."""
        k = dirs.shape[0]
        kk, rr = np.nonzero(np.abs(dirs).sum(axis=2))
        p = kk.size
        if p > 4 * k:
            return None
        U = np.zeros((dirs.shape[1], p))
        U[rr, np.arange(p)] = 1.0
        S = np.zeros((k, p))
        S[kk, np.arange(p)] = 1.0
        return U, dirs[kk, rr, :], None if p == k and np.array_equal(kk, np.arange(k)) else S

    def _derivatives_at(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`step_derivatives` evaluated at ``theta`` (the new anchor)."""
        return self._anchor_at(theta)[1]

    def _anchor_at(self, theta: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """Re-anchor the discretization's derivatives at ``theta``: ``([Phi_h, Gamma_h],
        (dPhi_h, dGamma_h))``, the exponential being the Van Loan exponential's diagonal block
        (the same series, so no second exponential)."""
        ns, nu, k, h = self.ns, self.nu, self.k, self.h_step
        m = ns + nu
        Mb = self._balanced(theta)
        if self._rank1 is not None and self._vl is not None:
            # the same Taylor polynomial's derivatives from the powers of Mb (the parameters
            # enter single rows: rank-one directions), no Van Loan blocks
            U, V, S = self._rank1
            self._dnorm = self._vl[2]
            nrm = float(np.abs(Mb).sum(axis=0).max()) * (1 + 1e-3)   # the Van Loan block's
            Ex, Lp = expm_frechet_rank1(Mb, U, V, norm=nrm)
            if S is not None:
                Lp = (S @ Lp.reshape(Lp.shape[0], -1)).reshape(k, m, m)
            Eh = Ex[:ns] / self._ratio[:ns]
            dE = Lp[:, :ns] / self._ratio[:ns]
            return self._set_anchor(theta, Eh, dE)
        if self._vl is not None:
            tpl, unscale, self._dnorm = self._vl
        else:
            dA, dB, _, _ = self.derivatives(theta)
            dMb = np.zeros((k, m, m))
            dMb[:, :ns, :ns], dMb[:, :ns, ns:] = dA * h, dB * h
            tpl, unscale, self._dnorm = self._van_loan_parts(dMb * self._ratio)
        blk = tpl.copy()
        blk[:, :m, :m] = Mb
        blk[:, m:, m:] = Mb
        nrm = float(np.abs(Mb).sum(axis=0).max()) * (1 + 1e-3)   # (methods: no wrapper cost)
        Ev = expm_small(blk, norm=nrm)
        return self._set_anchor(theta, Ev[0, :ns, :m] / self._ratio[:ns], Ev[:, :ns, m:] / unscale)

    def _set_anchor(self, theta: np.ndarray, Eh: np.ndarray, dE: np.ndarray
                    ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """Store the anchor's ``[Phi_h, Gamma_h]`` derivatives ``dE`` (new, contiguous)."""
        ns = self.ns
        self._dE = (dE[:, :, :ns], dE[:, :, ns:])       # views of dE
        self._W = dE.reshape(-1, dE.shape[2])
        self._anchor = np.array(theta, dtype=float)
        self.n_jacobian_updates += 1
        return Eh, self._dE

    # -- propagation ---------------------------------------------------------------------------
    def step_map(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r"""The whole sample interval as one map, ``x_next = E @ [x; u0]`` (``"zoh"``) or
        ``E @ [x; u0; u1]`` (``"zoh-mid"``: :math:`[\Phi_h^2,\ \Phi_h\Gamma_h,\ \Gamma_h]`),
        and its parameter derivatives ``W`` (``(k n_s, .)``, stacked over the parameters).

        Both are evaluated exactly at an anchor :math:`\theta^*` (one batched Van Loan
        exponential gives the derivatives and, as its diagonal block, the exponential of
        :meth:`step_matrices`) and re-anchored when the parameters have moved by more than
        ``min(jacobian_tol, DISCRETIZATION_TOL)`` (in ``h sum_k |dtheta_k| ||[dA_k, dB_k]||_1``);
        in between ``E(theta) = E(theta*) + sum_k dtheta_k dE_k(theta*)``, whose remainder is of
        the order of that movement squared: the filter's per-step exponentials are cached while
        the parameters settle (the estimates move by a few 1e-5 of their std against an exact
        exponential at every step, measured on C2).
        """
        a = self._map_anchor
        if a is not None:
            d = theta - a
            moved = float(np.abs(d).dot(self._dnorm))
            if moved == 0.0:
                return self._map0, self._mapW
            if moved <= self._map_tol:
                return self._map0 + d.dot(self._mapWk).reshape(self._map0.shape), self._mapW
        ns, k = self.ns, self.k
        if k:
            Eh, _ = self._anchor_at(theta)                   # [Phi_h, Gamma_h]
            dE = self._W.reshape(k, ns, Eh.shape[1])
        else:
            self.step_matrices(theta)
            Eh = self._E[2]
            dE = np.zeros((0,) + Eh.shape)
        if self.hold == "zoh":
            E, dEm = Eh, dE
        else:                          # two half steps: x_next = Ph (Ph x + Gh u0) + Gh u1
            Ph, Gh = Eh[:, :ns], Eh[:, ns:]
            # [Ph^2, Ph Gh] = Ph [Ph, Gh], its derivative dPh [Ph, Gh] + Ph [dPh, dGh]
            E = np.concatenate((Ph.dot(Eh), Gh), axis=1)
            dEm = np.concatenate((dE[:, :, :ns] @ Eh + Ph @ dE, dE[:, :, ns:]), axis=2)
        self._map0 = np.ascontiguousarray(E)
        self._mapW = np.ascontiguousarray(dEm).reshape(k * ns, E.shape[1])   # (new: no copies)
        self._mapWk = self._mapW.reshape(k, E.size)
        self._map_T = self._transition_product(E, dEm)
        self._map_anchor = np.array(theta, dtype=float)
        return self._map0, self._mapW

    def _transition_product(self, E: np.ndarray, dE: np.ndarray) -> np.ndarray:
        """``T`` with ``[x; d; u; 1] @ T`` the flattened ``[Phi | G | Gamma]`` ``(n_s, n_s + k +
        n_a)`` of the step map ``E = [Phi | Gamma]`` expanded at ``d = theta - theta*`` (``E*``,
        ``dE`` ``(k, n_s, n_s + n_a)``): ``E(theta) = E* + sum_k d_k dE_k`` and the parameter block
        ``G = [dE_k [x; u]]_k``. One scatter of ``E*``, ``dE`` and ``dE`` (``_transition_index``)."""
        if self._T_index is None or self._T_index[0] != E.shape:
            self._T_index = (E.shape,) + self._transition_index(E.shape[1] - self.ns)
        _, idx, shape = self._T_index
        T = np.zeros(shape)
        T.reshape(-1)[idx] = np.concatenate((E.reshape(-1), dE.reshape(-1), dE.reshape(-1)))
        return T

    def _transition_index(self, na: int) -> tuple[np.ndarray, tuple[int, int]]:
        """Where ``E*``, ``dE`` (rows ``d_k``: ``E(theta)``'s slopes) and ``dE`` again (rows ``x_j``,
        ``u_j``: the parameter block ``G``) go in the flattened ``_transition_product``."""
        ns, k = self.ns, self.k
        R, C = ns + k + na + 1, ns + k + na
        col = np.where(np.arange(ns + na) < ns, np.arange(ns + na), np.arange(ns + na) + k)
        i = np.arange(ns)[:, None]
        flat_e = (R - 1) * ns * C + i * C + col[None, :]                      # (ns, ns + na)
        kk = np.arange(k)[:, None, None]
        flat_d = (ns + kk) * ns * C + i[None] * C + col[None, None, :]       # (k, ns, ns + na)
        flat_g = col[None, None, :] * ns * C + i[None] * C + ns + kk          # row x_j / u_j
        return np.concatenate((flat_e.ravel(), flat_d.ravel(), flat_g.ravel())), (R, ns * C)

    def propagate(self, z: np.ndarray, u0: np.ndarray, u1: np.ndarray,
                  F_out: np.ndarray | None = None, n: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Mean propagation over one sample interval and the transition Jacobian ``F``.

        Parameters
        ----------
        z
            Augmented state at ``t_n``.
        u0, u1
            Input samples at ``t_n`` and ``t_n+1``.
        F_out
            Optional ``(L, L)`` buffer for ``F`` (identity outside the model-state rows, as left
            by a previous call), reused instead of a new array.
        n
            Sample index (unused: the linear system is time-invariant).

        Returns
        -------
        (z_next, F)
            The propagated mean and ``d z_next / d z`` (``(L, L)``).
        """
        xn, F = self.propagate_states(z, u0, u1, F_out, n)
        return np.concatenate((xn, z.reshape(-1)[self.ns:])), F

    def propagate_states(self, z: np.ndarray, u0: np.ndarray, u1: np.ndarray,
                         F_out: np.ndarray | None = None, n: int = 0
                         ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`propagate` with the model states of ``z_next`` only (``(n_s,)``; the
        parameters and biases are constant): the filter's step."""
        z = z.reshape(-1)
        ns, k = self.ns, self.k
        x, th = z[:ns], z[ns:ns + k]
        if self.propagation == "expm":
            F = self._IL.copy() if F_out is None else F_out
            if k:
                # step_map's expansion at d = theta - theta* and the transition's parameter block
                # as one product: [Phi | G | Gamma] = [x; d; u; 1] @ _map_T; then x_next =
                # [Phi | G | Gamma] [x; 0; u] (the filter's hot path: no per-block products)
                anchor = self._map_anchor
                d = th - anchor if anchor is not None else th
                if anchor is None or not np.abs(d).dot(self._dnorm) <= self._map_tol:
                    self.step_map(th)                    # re-anchored at th
                    d = th - self._map_anchor
                v = np.concatenate((x, d, u0, _ONE) if self.hold == "zoh" else (x, d, u0, u1, _ONE))
                E = v.dot(self._map_T).reshape(ns, v.size - 1)
                F[:ns, :ns + k] = E[:, :ns + k]
                v[ns:ns + k] = 0.0
                xn = E.dot(v[:-1])
            else:
                E, _ = self.step_map(th)
                xn = E.dot(np.concatenate((x, u0) if self.hold == "zoh" else (x, u0, u1)))
                F[:ns, :ns] = E[:, :ns]
        else:
            F = self._IL.copy()
            A, B, _, _ = self.matrices(th)
            xn = x
            for h, uu in self._intervals(u0, u1):
                xn, Fs = self._rk4(xn, uu, th, A, B, h)
                F = Fs @ F
        return xn, F

    def _intervals(self, u0: np.ndarray, u1: np.ndarray) -> list[tuple[float, np.ndarray]]:
        if self.hold == "zoh":
            return [(self.dt, u0)]
        return [(0.5 * self.dt, u0), (0.5 * self.dt, u1)]

    def _G(self, x: np.ndarray, u: np.ndarray, theta: np.ndarray) -> np.ndarray:
        dA, dB, _, _ = self.derivatives(theta)
        return (dA @ x + dB @ u).T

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

    def propagate_batch(self, Z: np.ndarray, u0: np.ndarray, u1: np.ndarray,
                        n: int = 0) -> np.ndarray:
        """Exact propagation of every row of ``Z`` (sigma points) with its own parameters."""
        Z = np.atleast_2d(Z)
        X, TH, _ = self.split(Z)
        A, B, _, _ = self.matrices(TH)
        ns = self.ns
        steps = self._intervals(u0, u1)
        Zn = Z.copy()
        if self.propagation == "expm":
            Mb = self._balanced(TH)
            E = expm_small(Mb, norm=float(np.max(np.sum(np.abs(Mb[:, :ns, :ns]), axis=-2))))
            E = E[:, :ns] / self._ratio[:ns]
            Phi, Gam = E[:, :, :ns], E[:, :, ns:]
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


#: either augmented system (the filters use only the methods both have)
AugmentedSystem = AugmentedModel | NonlinearAugmentedModel


def augmented_system(model: Model | NonlinearModel, data: Any, *, biases: Any,
                     propagation: str, jacobian_tol: float
                     ) -> tuple[TimeSeriesData, AugmentedSystem, str]:
    """The record matched to the model (:func:`as_time_data`), its augmented system and the
    record's declared input hold (``"zoh"``, ``"zoh-mid"`` or ``"none"``).

    The propagation holds the inputs over each sample (``"zoh"``) when the record says so, else
    (measured inputs, sampled at their time stamps) mid-interval: ``"zoh-mid"``, for a
    nonlinear model the RK4 simulator's input averaging. A nonlinear model is always propagated
    by that simulator's RK4 step (``propagation`` is a linear model's choice). ``biases="auto"``
    augments output biases on a recorded record (not a simulation's) unless the model has its
    own free ``bias_<output>`` parameters.
    """
    data, out_idx = as_time_data(data, model)
    if biases == "auto":
        from .time_domain import is_simulated
        biases = not is_simulated(data) and not any(
            f"bias_{o}" in model.free_names for o in data.output_names)
    hold = str(data.metadata.get("input_hold", "none"))
    if hold not in ("zoh", "zoh-mid", "none"):
        hold = "none"
    prop_hold = "zoh" if hold == "zoh" else "zoh-mid"
    nb = data.outputs.shape[1] if biases else 0
    if isinstance(model, NonlinearModel):
        return data, NonlinearAugmentedModel(model, data, out_idx, prop_hold, nb), hold
    return data, AugmentedModel(model, out_idx, prop_hold, data.dt, nb, propagation,
                                jacobian_tol), hold


def initial_distribution(sys: AugmentedSystem, model: Model | NonlinearModel,
                         data: TimeSeriesData,
                         sig: np.ndarray, *, initial_state: str, initial_std: Any,
                         initial_state_std: Any, bias_std: Any, field: str
                         ) -> tuple[np.ndarray, np.ndarray, dict[int, int], list[str]]:
    """Initial mean and covariance of the augmented state.

    Returns ``(z0, P0, measured_state, started_biased)``: ``measured_state[i] = j`` for model
    state ``i`` measured by output ``j`` (alpha, q), and the outputs whose first sample includes
    a free ``bias_`` parameter while the ``"measured"`` start uses it (the caller warns)."""
    y = data.outputs
    ns, k, L = sys.ns, sys.k, sys.L
    names = model.free_names
    outputs = list(data.output_names)
    z0 = np.zeros(L)
    z0[ns:ns + k] = sys.theta0
    x_std = np.full(ns, 1e-6)
    measured_state: dict[int, int] = {}
    for j, o in enumerate(outputs):
        if o in sys.state_names:
            i = sys.state_names.index(o)
            measured_state[i] = j
            x_std[i] = sig[j]
    if isinstance(sys, NonlinearAugmentedModel):   # absolute states: none is zero at trim
        z0[:ns] = sys.initial_state(data, initial_state)
    elif initial_state == "measured":
        for i, j in measured_state.items():
            z0[i] = y[0, j]
    x_std = values_by_name(initial_state_std, sys.state_names, x_std, "initial_state_std")
    params = [model.parameters[n] for n in names]
    if isinstance(initial_std, dict):
        th_std = values_by_name(initial_std, names, np.zeros(k), "initial_std")
        for i, p in enumerate(params):
            if p.name not in initial_std:
                th_std[i] = math.sqrt(prior_variance(p.prior, p.value, 0.5))
    else:
        rel = float(initial_std)
        th_std = np.array([math.sqrt(prior_variance(p.prior, p.value, rel)) for p in params])
    # the model's own measurement biases (bias_<output>): a zero start has no scale of its
    # own, so without a prior or a given std they start with the channel's std (as the
    # filter's `biases` do)
    given = initial_std if isinstance(initial_std, dict) else {}
    started_biased = []
    for j, o in enumerate(outputs):
        kb = names.index(f"bias_{o}") if f"bias_{o}" in names else None
        if kb is None:
            continue
        if params[kb].prior is None and params[kb].name not in given:
            th_std[kb] = max(float(np.std(y[:, j])), float(sig[j]))
        if initial_state == "measured" and j in measured_state.values():
            started_biased.append(o)
    p0 = np.r_[x_std**2, th_std**2]
    if sys.nb:
        b_std = values_by_name(bias_std, outputs, np.maximum(np.std(y, axis=0), sig), "bias_std")
        p0 = np.r_[p0, b_std**2]
    if np.any(~np.isfinite(p0)) or np.any(p0 <= 0):
        raise InputError("initial standard deviations must be finite and > 0",
                         field=field, fix="give positive values")
    return z0, np.diag(p0), measured_state, started_biased
