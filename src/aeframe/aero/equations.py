r"""The note's equations as matrices: Eqs. (1)-(2) assembled, Eqs. (3)-(4) residualization, F.

This module is the one place where the aeroelastic equations become matrices (the estimation
model class built on it is :class:`aeframe.aero.modal.ModalModel`). Every estimation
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

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..lti.statespace import StateSpace
from .aircraft import Aircraft, load_aircraft

OUTPUT_NAMES = ("alpha", "q", "a_z")


OUTPUT_UNITS = ("rad", "rad/s", "g")


INPUT_NAMES = ("delta",)


INPUT_UNITS = ("rad",)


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
    mask = np.ones(n, dtype=bool)
    mask[res] = False
    keep = np.flatnonzero(mask)   # (setdiff1d costs ~10x more; this runs in every residualized assembly)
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
    return StateSpace(A, B, C, D, state_names=names, input_names=list(INPUT_NAMES),
                      output_names=list(OUTPUT_NAMES), output_units=list(OUTPUT_UNITS),
                      input_units=list(INPUT_UNITS))



def modal_system(aircraft: Aircraft, values: Mapping[str, complex] | None = None) -> ModalSystem:
    """Coefficient-matrix form of the aircraft's Eqs. (1)-(2).

    ``values`` overrides aircraft quantities by parameter name (see
    :meth:`Aircraft.quantities`); values may be complex (complex-step differentiation).
    """
    ac = aircraft
    v = values or {}
    n = ac.n_modes

    def get(name, default):
        return v.get(name, default)

    qsc = ac.dynamic_pressure * ac.wing_area * ac.chord
    dtype = complex if any(isinstance(x, complex) or np.iscomplexobj(x) for x in v.values()) \
        else float
    gamma = np.zeros((2 + n, 3 + 2 * n), dtype=dtype)
    for r, axis in enumerate(("z", "m")):
        for c, x in enumerate(("alpha", "q", "delta")):
            name = f"C{axis}_{x}"
            gamma[r, c] = get(name, ac.derivatives[name])
    omega = np.zeros(n, dtype=dtype)
    zeta = np.zeros(n, dtype=dtype)
    mass = np.zeros(n, dtype=dtype)
    for i, m in enumerate(ac.modes):
        k = i + 1
        omega[i] = get(f"omega_{k}", m.omega)
        zeta[i] = get(f"zeta_{k}", m.zeta)
        mass[i] = get(f"M_{k}", m.generalized_mass)
        gamma[0, 3 + i] = get(f"Cz_eta_{k}", m.Cz_eta)
        gamma[0, 3 + n + i] = get(f"Cz_etadot_{k}", m.Cz_etadot)
        gamma[1, 3 + i] = get(f"Cm_eta_{k}", m.Cm_eta)
        gamma[1, 3 + n + i] = get(f"Cm_etadot_{k}", m.Cm_etadot)
        gamma[2 + i, 0] = get(f"Ceta_{k}_alpha", m.C_alpha)
        gamma[2 + i, 1] = get(f"Ceta_{k}_q", m.C_q)
        gamma[2 + i, 2] = get(f"Ceta_{k}_delta", m.C_delta)
        for j in range(n):
            gamma[2 + i, 3 + j] = get(f"Ceta_{k}_eta_{j + 1}", m.C_eta[j])
            gamma[2 + i, 3 + n + j] = get(f"Ceta_{k}_etadot_{j + 1}", m.C_etadot[j])
    return ModalSystem(
        kz=ac.density * ac.airspeed * ac.wing_area / (2 * ac.mass),
        km=qsc / ac.pitch_inertia,
        tau=ac.chord / (2 * ac.airspeed),
        u_over_g=ac.airspeed / ac.gravity,
        gamma=gamma, omega=omega, zeta=zeta, k_eta=qsc / mass,
        mode_labels=[str(i + 1) for i in range(n)],
    )


def equivalent_derivatives(aircraft: Aircraft | str, residualize: Sequence[int] | None = None
                           ) -> dict[str, float]:
    """Equivalent rigid derivatives with modes folded in quasi-statically (Eqs. 3-4, any modes).

    Parameters
    ----------
    aircraft
        The aircraft.
    residualize
        1-based mode numbers to fold in (default: all). The others are *dropped*, as a rigid
        estimation model that ignores them would.

    Returns
    -------
    dict
        ``{"Cz_alpha": ..., ..., "Cm_delta": ...}``: the note's :math:`C'_{z_x}, C'_{m_x}`.
    """
    aircraft = load_aircraft(aircraft)      # a built-in name or TOML path works too
    sys = modal_system(aircraft)
    if residualize is not None:
        bad = [i for i in residualize if isinstance(i, bool) or not isinstance(i, int | np.integer)
               or not 1 <= i <= sys.n_modes]
        if bad:
            from ..core.errors import InputError
            raise InputError(f"mode number(s) {bad} not among the aircraft's modes 1..{sys.n_modes}",
                             field="residualize", fix="give 1-based mode numbers")
    res = list(range(sys.n_modes)) if residualize is None else [i - 1 for i in residualize]
    sub = sys.subset(res)
    g = equivalent_coefficients(sub.gamma, sub.stiffness, range(sub.n_modes)) if res else sub.gamma
    return _rigid_derivatives(g)


def _rigid_derivatives(gamma: np.ndarray) -> dict[str, float]:
    """The six derivatives in rows z, m and columns alpha, q_hat, delta of a coefficient matrix."""
    return {f"C{axis}_{x}": float(np.real(gamma[r, c]))
            for r, axis in enumerate(("z", "m")) for c, x in enumerate(("alpha", "q", "delta"))}

