r"""State-space assembly of Eqs. (1)-(2), residualization (Eqs. 3-4) and frequency responses.

This module is the one place where the aeroelastic equations become matrices. Every estimation
model (full, truncated, residualized, rigid) is the same :class:`ModalSystem` with a different
set of modes kept, dropped or residualized; every estimator sees only the resulting
:class:`StateSpace` and its frequency response.

Coefficient-matrix form
-----------------------
Write the bracketed terms of Eqs. (1a), (1b) and (2) as rows of one matrix :math:`\Gamma`
acting on :math:`v = [\alpha,\ q\,c/2u,\ \delta,\ \eta_1..\eta_n,\ \dot\eta_1 c/2u..\dot\eta_n c/2u]`:

.. math::

    \dot\alpha = q + k_z \Gamma_z v,\qquad \dot q = k_m \Gamma_m v,\qquad
    \ddot\eta_i + 2\zeta_i\omega_i\dot\eta_i + \omega_i^2\eta_i = k_{\eta_i}\Gamma_{\eta_i} v

with :math:`k_z = \rho u S/2m`, :math:`k_m = \rho u^2 S c/2I_y`,
:math:`k_{\eta_i} = \rho u^2 S c/2M_i`. Rows of :math:`\Gamma` are ``[z, m, eta_1..eta_n]``.

Residualizing a set :math:`R` of modes (quasi-static: :math:`\ddot\eta_R = \dot\eta_R = 0`) gives
:math:`(K_R - \Gamma_{R,\eta_R})\,\eta_R = \Gamma_{R,\bar R} v_{\bar R}` with
:math:`K_i = 2M_i\omega_i^2/\rho u^2 S c` (Eq. 3), and substituting into every remaining row

.. math::

    \Gamma' = \Gamma_{\cdot,\bar R} + \Gamma_{\cdot,\eta_R}(K_R - \Gamma_{R,\eta_R})^{-1}\Gamma_{R,\bar R}

which for one mode is the note's Eq. (4), :math:`C'_x = C_x + F\,C_{\eta_1}C^{\eta_1}_x`.
This is exactly ``control.modred(..., 'matchdc')`` on the states :math:`(\eta_R, \dot\eta_R)`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

OUTPUT_NAMES = ("alpha", "q", "a_z")
OUTPUT_UNITS = ("rad", "rad/s", "g")
INPUT_NAMES = ("delta",)
INPUT_UNITS = ("rad",)


# ---------------------------------------------------------------------------------------------
# plain containers
# ---------------------------------------------------------------------------------------------
@dataclass
class StateSpace:
    """Continuous-time LTI system ``x' = A x + B u, y = C x + D u`` (arrays may carry batch axes)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    state_names: list[str] = field(default_factory=list)
    input_names: list[str] = field(default_factory=lambda: list(INPUT_NAMES))
    output_names: list[str] = field(default_factory=lambda: list(OUTPUT_NAMES))
    output_units: list[str] = field(default_factory=lambda: list(OUTPUT_UNITS))
    input_units: list[str] = field(default_factory=lambda: list(INPUT_UNITS))

    @property
    def n_states(self) -> int:
        return self.A.shape[-1]

    def poles(self) -> np.ndarray:
        """Eigenvalues of ``A`` (rad/s)."""
        return np.linalg.eigvals(self.A)

    def frequency_response(self, omega: np.ndarray) -> np.ndarray:
        """``H(j omega)``, shape ``(..., n_freq, n_out, n_in)``."""
        return freqresp(self.A, self.B, self.C, self.D, omega)


@dataclass
class ModalSystem:
    """Eqs. (1)-(2) in coefficient-matrix form (see the module docstring).

    ``gamma`` has rows ``[z, m, eta_1..eta_n]`` and columns
    ``[alpha, q_hat, delta, eta_1..eta_n, etadot_hat_1..etadot_hat_n]``; entries may be complex
    (complex-step differentiation passes through unchanged).
    """

    kz: float
    km: float
    tau: float          # c / 2u: makes q and eta-dot non-dimensional
    u_over_g: float
    gamma: np.ndarray
    omega: np.ndarray
    zeta: np.ndarray
    k_eta: np.ndarray   # rho u^2 S c / 2 M_i
    mode_labels: list[str] = field(default_factory=list)

    @property
    def n_modes(self) -> int:
        return self.omega.shape[0]

    @property
    def stiffness(self) -> np.ndarray:
        """``K_i = 2 M_i omega_i^2 / (rho u^2 S c) = omega_i^2 / k_eta_i``."""
        return self.omega**2 / self.k_eta

    def flexibility_index(self) -> np.ndarray:
        """The note's ``F_i = (K_i - C^{eta_i}_{eta_i})^{-1}`` for every mode."""
        n = self.n_modes
        return 1.0 / (self.stiffness - self.gamma[2 + np.arange(n), 3 + np.arange(n)])

    def subset(self, modes: Sequence[int]) -> ModalSystem:
        """Keep only ``modes`` (0-based), dropping the others' states and coefficients (truncation)."""
        m = np.asarray(list(modes), dtype=int)
        n = self.n_modes
        rows = np.r_[0, 1, 2 + m]
        cols = np.r_[0, 1, 2, 3 + m, 3 + n + m]
        return ModalSystem(self.kz, self.km, self.tau, self.u_over_g,
                           self.gamma[np.ix_(rows, cols)], self.omega[m], self.zeta[m],
                           self.k_eta[m], [self.mode_labels[i] for i in m] if self.mode_labels else [])

    def residualize(self, modes: Sequence[int]) -> ModalSystem:
        """Treat ``modes`` (0-based) as quasi-static and fold them into the remaining rows (Eq. 4)."""
        res = sorted(set(int(i) for i in modes))
        keep = [i for i in range(self.n_modes) if i not in res]
        if not res:
            return self
        gamma_red = equivalent_coefficients(self.gamma, self.stiffness, res)
        k = np.asarray(keep, dtype=int)
        return ModalSystem(self.kz, self.km, self.tau, self.u_over_g, gamma_red, self.omega[k],
                           self.zeta[k], self.k_eta[k],
                           [self.mode_labels[i] for i in keep] if self.mode_labels else [])

    def statespace(self) -> StateSpace:
        """Assemble ``A, B, C, D`` with states ``[alpha, q, eta_1..eta_n, etadot_1..etadot_n]``."""
        return assemble(self)


def equivalent_coefficients(gamma: np.ndarray, stiffness: np.ndarray,
                            residualized: Sequence[int]) -> np.ndarray:
    """Fold quasi-static modes into the remaining equations: Eqs. (3)-(4) for any set of modes.

    Parameters
    ----------
    gamma
        Coefficient matrix, rows ``[z, m, eta_1..eta_n]``, columns
        ``[alpha, q_hat, delta, eta_1..eta_n, etadot_hat_1..etadot_hat_n]``.
    stiffness
        ``K_i = 2 M_i omega_i^2 / (rho u^2 S c)`` for all ``n`` modes.
    residualized
        0-based indices of the modes to treat as quasi-static.

    Returns
    -------
    numpy.ndarray
        The reduced coefficient matrix: rows ``[z, m, kept modes]``, columns
        ``[alpha, q_hat, delta, eta_kept, etadot_hat_kept]``. Rows ``z`` and ``m`` of columns
        ``alpha, q_hat, delta`` are the equivalent derivatives :math:`C'_{z_x}, C'_{m_x}`.
    """
    n = stiffness.shape[0]
    res = np.asarray(sorted(set(int(i) for i in residualized)), dtype=int)
    keep = np.setdiff1d(np.arange(n), res)
    rows_keep = np.r_[0, 1, 2 + keep]
    cols_other = np.r_[0, 1, 2, 3 + keep, 3 + n + keep]   # eta-dot of residualized modes is zero
    rows_r, cols_eta_r = 2 + res, 3 + res
    # (K_R - Gamma_{R,eta_R}) eta_R = Gamma_{R, other} v_other   (Eq. 3 for a set of modes)
    a_rr = np.diag(stiffness[res]) - gamma[np.ix_(rows_r, cols_eta_r)]
    eta_ss = np.linalg.solve(a_rr, gamma[np.ix_(rows_r, cols_other)])
    return (gamma[np.ix_(rows_keep, cols_other)]
            + gamma[np.ix_(rows_keep, cols_eta_r)] @ eta_ss)


def assemble(sys: ModalSystem) -> StateSpace:
    """Build the state-space matrices of Eqs. (1), (2) and (5). Complex-step safe."""
    n = sys.n_modes
    ns = 2 + 2 * n
    g = sys.gamma
    dtype = np.result_type(g, sys.omega, sys.zeta, sys.k_eta, float)
    # column scaling from state x to v: q and eta-dot carry c/2u
    scale = np.r_[1.0, sys.tau, np.ones(n), np.full(n, sys.tau)]
    state_cols = np.r_[0, 1, 3 + np.arange(2 * n)]
    gx = g[:, state_cols] * scale
    gd = g[:, 2]
    A = np.zeros((ns, ns), dtype=dtype)
    B = np.zeros((ns, 1), dtype=dtype)
    A[0] = sys.kz * gx[0]
    A[0, 1] += 1.0
    A[1] = sys.km * gx[1]
    B[0, 0] = sys.kz * gd[0]
    B[1, 0] = sys.km * gd[1]
    if n:
        i = np.arange(n)
        A[2 + i, 2 + n + i] = 1.0
        A[2 + n:] = sys.k_eta[:, None] * gx[2:]
        A[2 + n + i, 2 + i] -= sys.omega**2
        A[2 + n + i, 2 + n + i] -= 2.0 * sys.zeta * sys.omega
        B[2 + n:, 0] = sys.k_eta * gd[2:]
    # outputs alpha, q, a_z = (u/g)(alpha' - q)   (Eq. 5)
    C = np.zeros((3, ns), dtype=dtype)
    D = np.zeros((3, 1), dtype=dtype)
    C[0, 0] = 1.0
    C[1, 1] = 1.0
    C[2] = sys.u_over_g * A[0]
    C[2, 1] -= sys.u_over_g
    D[2, 0] = sys.u_over_g * B[0, 0]
    labels = sys.mode_labels or [str(k + 1) for k in range(n)]
    names = ["alpha", "q"] + [f"eta_{m}" for m in labels] + [f"etadot_{m}" for m in labels]
    return StateSpace(A, B, C, D, state_names=names)


# ---------------------------------------------------------------------------------------------
# frequency responses
# ---------------------------------------------------------------------------------------------
def _check_omega(omega) -> np.ndarray:
    w = np.asarray(omega, dtype=float)
    if w.ndim != 1 or w.size == 0:
        raise ValueError(f"omega must be a non-empty 1-D array of frequencies in rad/s, got shape "
                         f"{w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("omega contains NaN or inf; pass finite frequencies in rad/s")
    return w


def freqresp(A, B, C, D, omega) -> np.ndarray:
    """General frequency response ``C (j omega I - A)^{-1} B + D`` for all frequencies at once.

    ``A`` may carry leading batch axes; the result has shape ``(..., n_freq, n_out, n_in)``.
    """
    w = _check_omega(omega)
    A, B, C, D = (np.asarray(x) for x in (A, B, C, D))
    n = A.shape[-1]
    M = 1j * w[:, None, None] * np.eye(n) - A[..., None, :, :]
    X = np.linalg.solve(M, np.broadcast_to(B[..., None, :, :], M.shape[:-1] + B.shape[-1:]))
    return C[..., None, :, :] @ X + D[..., None, :, :]


def _small_inv(M: np.ndarray) -> np.ndarray:
    """Inverse of a stack of tiny matrices; closed form for 1x1 and 2x2 (numpy's per-matrix
    LAPACK call dominates otherwise)."""
    p = M.shape[-1]
    if p == 1:
        return 1.0 / M
    if p == 2:
        a, b, c, d = M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1]
        det = a * d - b * c
        out = np.empty_like(M)
        out[..., 0, 0] = d / det
        out[..., 0, 1] = -b / det
        out[..., 1, 0] = -c / det
        out[..., 1, 1] = a / det
        return out
    return np.linalg.inv(M)


class SchurFrequencyResponse:
    r"""Fast batched frequency responses when parameters touch only a block of states.

    Partition the states into ``p`` (rows/columns of ``A``, rows of ``B`` and columns of ``C`` that
    depend on the free parameters) and ``e`` (the rest, constant). Eliminating :math:`x_e` gives
    for every frequency

    .. math::

        (sI - A_{pp} - A_{pe}G A_{ep})\,x_p = (B_p + A_{pe}G B_e)\,u,\qquad
        y = (C_p + C_e G A_{ep})\,x_p + (C_e G B_e + D)\,u,\qquad G = (sI - A_{ee})^{-1},

    so the elastic part (``G`` and the four products) is computed once per frequency grid and reused
    for every parameter set, leaving a ``p x p`` solve per frequency and parameter set (closed form
    for the rigid-derivative case ``p = 2``).
    """

    def __init__(self, A0, B0, C0, D0, p_index, omega) -> None:
        self.omega = _check_omega(omega)
        self.s = 1j * self.omega
        ns = A0.shape[-1]
        self.p = np.asarray(p_index, dtype=int)
        self.e = np.setdiff1d(np.arange(ns), self.p)
        p, e = self.p, self.e
        nf, npp = self.omega.size, p.size
        ny, nu = C0.shape[0], B0.shape[1]
        if e.size:
            Mee = self.s[:, None, None] * np.eye(e.size) - A0[np.ix_(e, e)]
            rhs = np.concatenate([A0[np.ix_(e, p)], B0[e]], axis=1)
            Ge = np.linalg.solve(Mee, np.broadcast_to(rhs, (nf,) + rhs.shape))
            Ape, Ce = A0[np.ix_(p, e)], C0[:, e]
            self.P = Ape @ Ge[..., :npp]
            self.Q = Ape @ Ge[..., npp:]
            self.T1 = Ce @ Ge[..., :npp]
            self.T2 = Ce @ Ge[..., npp:]
        else:
            self.P = np.zeros((nf, npp, npp), complex)
            self.Q = np.zeros((nf, npp, nu), complex)
            self.T1 = np.zeros((nf, ny, npp), complex)
            self.T2 = np.zeros((nf, ny, nu), complex)
        self._sI = self.s[:, None, None] * np.eye(npp)

    def blocks(self, A, B, C):
        """Extract the varying blocks ``A_pp, B_p, C_p`` from (batched) full matrices."""
        p = self.p
        return A[..., p[:, None], p[None, :]], B[..., p, :], C[..., :, p]

    def _reduced(self, App, Bp):
        M = self._sI - App[:, None] - self.P[None]
        Minv = _small_inv(M)
        xp = Minv @ (Bp[:, None] + self.Q[None])
        return Minv, xp

    def evaluate(self, App, Bp, Cp, D) -> np.ndarray:
        """Responses for a batch: ``App (b,p,p)``, ``Bp (b,p,nu)``, ``Cp (b,ny,p)``, ``D (b,ny,nu)``."""
        _, xp = self._reduced(App, Bp)
        return (Cp[:, None] + self.T1[None]) @ xp + self.T2[None] + D[:, None]

    def evaluate_with_jacobian(self, App, Bp, Cp, D, dApp, dBp, dCp, dD):
        """Responses and their derivatives.

        ``dApp`` etc. have shape ``(k, ...)`` (the same for every batch member, affine case) or
        ``(b, k, ...)``. Returns ``H (b,nf,ny,nu)`` and ``dH (b,nf,ny,nu,k)``.
        """
        Minv, xp = self._reduced(App, Bp)
        Ceff = Cp[:, None] + self.T1[None]                             # (b,nf,ny,p)
        H = Ceff @ xp + self.T2[None] + D[:, None]
        if dApp.ndim == 3:                                             # affine: shared derivatives
            dApp, dBp, dCp, dD = (x[None] for x in (dApp, dBp, dCp, dD))
        # d x_p = M^{-1} (dA_pp x_p + dB_p);  dH = Ceff d x_p + dC_p x_p + dD
        r = np.einsum("bkij,bfju->bfiuk", dApp, xp) + np.moveaxis(dBp, 1, -1)[:, None]
        dxp = np.einsum("bfij,bfjuk->bfiuk", Minv, r)
        dH = (np.einsum("bfyi,bfiuk->bfyuk", Ceff, dxp)
              + np.einsum("bkyi,bfiu->bfyuk", dCp, xp)
              + np.moveaxis(dD, 1, -1)[:, None])
        return H, dH
