"""The aeroelastic estimation model family: one class, a partition of the modes.

Every mode of the aircraft is either *dynamic* (kept with its two states), *residualized*
(quasi-static, folded into the other equations by Eq. 4) or *dropped* (truncated). The four
built-in models ``full``, ``truncated``, ``residualized`` and ``rigid`` are this class with
different partitions; the state-space assembly is :func:`aeframe.statespace.assemble`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from ..core.errors import ParameterError
from ..core.model import Model
from ..core.parameters import RIGID_DERIVATIVES, Parameter, ParameterSet
from ..core.priors import Prior
from ..lti.statespace import StateSpace
from .aircraft import Aircraft, load_aircraft
from .equations import ModalSystem, _rigid_derivatives, equivalent_derivatives, modal_system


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
        free = None if free is None else _names(free, "free")
        fixed = None if fixed is None else _names(fixed, "fixed")
        if free is not None and fixed is not None and set(free) & set(fixed):
            raise ParameterError(f"{sorted(set(free) & set(fixed))} listed both as free and as "
                                 "fixed", field="fixed", fix="name each parameter in one list")
        if free is not None:
            self.parameters.set_free(self.parameters.names, False)
            self.parameters.set_free(free, True)
        if fixed is not None:
            self.parameters.set_free(fixed, False)
            if not self.parameters.free_names:
                raise ParameterError(f"fixed = {fixed} leaves no parameter to estimate",
                                     field="fixed", fix="fix fewer parameters (or free= others)")
        if bounds is not None and not isinstance(bounds, Mapping):
            raise ParameterError(f"bounds must be a mapping name -> (lower, upper), got "
                                 f"{type(bounds).__name__}", field="bounds",
                                 fix="e.g. bounds={'Cz_alpha': (-10, 0)}")
        for name, b in (bounds or {}).items():
            lo, hi = _bound_pair(name, b)
            p = self.parameters[name]
            p.lower, p.upper = lo, hi
        if values is not None and not isinstance(values, Mapping):
            raise ParameterError(f"values must be a mapping name -> number, got {values!r}",
                                 field="values", fix="e.g. values={'Cz_alpha': -3.0}")
        if values:    # after the bounds: a start value may be given inside new, tighter bounds
            self.parameters.set_values(dict(values))
        for name in bounds or {}:
            p = self.parameters[name]
            if not p.lower <= p.value <= p.upper:
                raise ParameterError(f"value {p.value} outside the new bounds [{p.lower}, {p.upper}]",
                                     field=name, fix="widen the bounds or change the value")
        if priors is not None and not isinstance(priors, Mapping):
            raise ParameterError(f"priors must be a mapping name -> Prior, got "
                                 f"{type(priors).__name__}", field="priors",
                                 fix="e.g. priors={'Cz_alpha': aeframe.Normal(-2.9, 0.5)}")
        for name, prior in (priors or {}).items():
            if not isinstance(prior, Prior):
                raise ParameterError(f"prior {prior!r} is not an aeframe Prior", field=f"priors.{name}",
                                     fix="use aeframe.Normal/Uniform/LogNormal (in a study spec: "
                                         "{kind = \"normal\", mean = .., std = ..})")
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

    def context(self) -> dict[str, Any]:
        """The aircraft's name and the Eq. (4) prediction of the rigid derivatives (all modes
        folded in), recorded beside results."""
        return {"aircraft": self.aircraft.name,
                "eq4_prediction": equivalent_derivatives(self.aircraft)}

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(aircraft={self.aircraft.name!r}, dynamic="
                f"{[i + 1 for i in self.dynamic_modes]}, residualized="
                f"{[i + 1 for i in self.residualized_modes]}, free={self.free_names})")


def _names(v: Any, field: str) -> list[str]:
    """A parameter-name list from a name or an iterable of names (a named error otherwise)."""
    items = [v] if isinstance(v, str) else v
    try:
        items = list(items)
    except TypeError:
        items = None
    if items is None or not all(isinstance(n, str) for n in items):
        raise ParameterError(f"{field} must be a parameter name or a list of names, got {v!r}",
                             field=field, fix=f"e.g. {field}=['Cz_alpha', 'Cm_q']")
    return items


def _bound_pair(name: str, b: Any) -> tuple[float, float]:
    """``(lower, upper)`` of a bounds entry: two numbers, lower < upper (NaN is not a bound)."""
    fix = f"give two numbers lower < upper, e.g. bounds={{'{name}': (-10.0, 0.0)}}"
    if isinstance(b, str | bytes) or not hasattr(b, "__len__") or len(b) != 2:
        raise ParameterError(f"bounds must be (lower, upper), got {b!r}", field=f"bounds.{name}",
                             fix=fix)
    try:
        lo, hi = (float(x) for x in b)
    except (TypeError, ValueError):
        raise ParameterError(f"bounds must be numbers, got {b!r}", field=f"bounds.{name}",
                             fix=fix) from None
    if math.isnan(lo) or math.isnan(hi) or not lo < hi:
        raise ParameterError(f"bounds {b!r} are not lower < upper", field=f"bounds.{name}", fix=fix)
    return lo, hi
