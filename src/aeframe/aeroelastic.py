"""The aeroelastic estimation model family: one class, a partition of the modes.

Every mode of the aircraft is either *dynamic* (kept with its two states), *residualized*
(quasi-static, folded into the other equations by Eq. 4) or *dropped* (truncated). The four
built-in models ``full``, ``truncated``, ``residualized`` and ``rigid`` are this class with
different partitions; the state-space assembly is :func:`aeframe.statespace.assemble`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from .aircraft import Aircraft, load_aircraft
from .errors import ParameterError
from .model import Model
from .parameters import RIGID_DERIVATIVES, Parameter, ParameterSet
from .priors import Prior
from .statespace import ModalSystem, StateSpace, equivalent_coefficients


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


def equivalent_derivatives(aircraft: Aircraft, residualize: Sequence[int] | None = None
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
    sys = modal_system(aircraft)
    res = list(range(sys.n_modes)) if residualize is None else [i - 1 for i in residualize]
    sub = sys.subset(res)
    g = equivalent_coefficients(sub.gamma, sub.stiffness, range(sub.n_modes)) if res else sub.gamma
    return _rigid_derivatives(g)


def _rigid_derivatives(gamma: np.ndarray) -> dict[str, float]:
    """The six derivatives in rows z, m and columns alpha, q_hat, delta of a coefficient matrix."""
    return {f"C{axis}_{x}": float(np.real(gamma[r, c]))
            for r, axis in enumerate(("z", "m")) for c, x in enumerate(("alpha", "q", "delta"))}


def _parse_modes(spec: Iterable[int] | None, n: int, option: str) -> list[int]:
    if spec is None:
        return []
    if isinstance(spec, int | str):
        spec = [spec]
    out = []
    for m in spec:
        try:
            k = int(m)
        except (TypeError, ValueError):
            raise ParameterError(f"mode number {m!r} is not an integer", field=option,
                                 fix=f"give 1-based mode numbers between 1 and {n}") from None
        if not 1 <= k <= n or isinstance(m, bool):
            raise ParameterError(f"mode {m!r} does not exist (the aircraft has {n} modes)",
                                 field=option, fix=f"give 1-based mode numbers between 1 and {n}")
        if k - 1 in out:
            raise ParameterError(f"mode {k} listed twice", field=option, fix="list each mode once")
        out.append(k - 1)
    return out


class ModalModel(Model):
    """Short period plus elastic modes, each mode dynamic, residualized or dropped.

    Parameters
    ----------
    aircraft
        :class:`~aeframe.aircraft.Aircraft`, a built-in name or a TOML path.
    dynamic
        1-based numbers of the modes kept with their dynamics.
    residualized
        1-based numbers of the modes treated as quasi-static (Eq. 3). Modes in neither list are
        dropped.
    free
        Parameter names to estimate (default: the six rigid derivatives). Any aircraft quantity of a
        retained mode (``omega_1``, ``zeta_2``, ``Cz_eta_1``, ``Ceta_1_alpha``, ...) may be named.
    fixed
        Parameter names to hold fixed (applied after ``free``).
    values
        Override parameter values by name (e.g. a starting guess).
    priors
        ``{name: Prior}`` for Bayesian estimators.
    bounds
        ``{name: (lower, upper)}``.
    """

    def __init__(self, aircraft: Aircraft | str, *, dynamic: Iterable[int] | None = None,
                 residualized: Iterable[int] | None = None, free: Iterable[str] | None = None,
                 fixed: Iterable[str] | None = None, values: Mapping[str, float] | None = None,
                 priors: Mapping[str, Prior] | None = None,
                 bounds: Mapping[str, tuple[float, float]] | None = None) -> None:
        self.aircraft = load_aircraft(aircraft)
        n = self.aircraft.n_modes
        self.dynamic_modes = sorted(_parse_modes(dynamic, n, "dynamic"))
        self.residualized_modes = sorted(_parse_modes(residualized, n, "residualized"))
        both = set(self.dynamic_modes) & set(self.residualized_modes)
        if both:
            raise ParameterError(f"mode(s) {sorted(k + 1 for k in both)} both dynamic and "
                                 "residualized", field="residualized", fix="put each mode in one list")
        self.parameters = self._build_parameters()
        self.parameters.set_free(RIGID_DERIVATIVES, True)
        if free is not None:
            free = [free] if isinstance(free, str) else list(free)
            self.parameters.set_free(self.parameters.names, False)
            self.parameters.set_free(free, True)
        if fixed is not None:
            self.parameters.set_free([fixed] if isinstance(fixed, str) else list(fixed), False)
        for name, (lo, hi) in (bounds or {}).items():
            p = self.parameters[name]
            p.lower, p.upper = float(lo), float(hi)
        if values:    # after the bounds: a start value may be given inside new, tighter bounds
            self.parameters.set_values(dict(values))
        for name in bounds or {}:
            p = self.parameters[name]
            if not p.lower <= p.value <= p.upper:
                raise ParameterError(f"value {p.value} outside the new bounds [{p.lower}, {p.upper}]",
                                     field=name, fix="widen the bounds or change the value")
        for name, prior in (priors or {}).items():
            self.parameters[name].prior = prior

    # Which aircraft quantities a partition can see: dropped modes vanish entirely; residualized
    # modes lose their damping and every eta-dot coefficient that multiplies their own rate.
    def _relevant(self, name: str) -> bool:
        retained = set(self.dynamic_modes) | set(self.residualized_modes)
        parts = name.split("_")
        modes = [int(x) - 1 for x in parts if x.isdigit()]
        if any(m not in retained for m in modes):
            return False
        res = set(self.residualized_modes)
        if parts[0] == "zeta" and modes[0] in res:
            return False
        if "etadot" in parts:
            rate_mode = modes[-1]      # Cz_etadot_i, Cm_etadot_i, Ceta_i_etadot_j: the rate's mode
            if rate_mode in res:
                return False
        return True

    def _build_parameters(self) -> ParameterSet:
        ps = ParameterSet()
        for name, (value, unit, desc) in self.aircraft.quantities().items():
            if not self._relevant(name):
                continue
            lo, hi = -math.inf, math.inf
            if name in RIGID_DERIVATIVES:
                span = 10.0 * max(abs(value), 1.0)
                lo, hi = value - span, value + span
            elif name.split("_")[0] in ("omega", "M"):
                lo = 0.0
            elif name.startswith("zeta_"):
                lo, hi = 0.0, 1.0
            ps.add(Parameter(name, value, unit=unit, lower=lo, upper=hi, description=desc))
        return ps

    def system(self, values: Mapping[str, complex] | None = None) -> ModalSystem:
        """The reduced :class:`~aeframe.statespace.ModalSystem` this model assembles."""
        sys = modal_system(self.aircraft, values)
        retained = sorted(self.dynamic_modes + self.residualized_modes)
        sub = sys.subset(retained)
        local_res = [retained.index(i) for i in self.residualized_modes]
        return sub.residualize(local_res)

    def assemble(self, values: Mapping[str, complex]) -> StateSpace:
        return self.system(values).statespace()

    def flexibility_index(self) -> np.ndarray:
        """F of every aircraft mode (Eq. 4) at the current parameter values."""
        return modal_system(self.aircraft, self._values(self.parameters.full_vector())
                            ).flexibility_index()

    def equivalent_derivatives(self) -> dict[str, float]:
        """Rigid derivatives with this model's residualized modes folded in (Eq. 4)."""
        return _rigid_derivatives(self.system(self._values(self.parameters.full_vector())).gamma)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(aircraft={self.aircraft.name!r}, dynamic="
                f"{[i + 1 for i in self.dynamic_modes]}, residualized="
                f"{[i + 1 for i in self.residualized_modes]}, free={self.free_names})")
