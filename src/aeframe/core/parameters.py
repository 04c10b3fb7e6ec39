"""Named model parameters (value, unit, bounds, prior, free/fixed) and the set that holds them."""

from __future__ import annotations

import math
import weakref
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from .errors import ParameterError

if TYPE_CHECKING:
    from .priors import Prior

@dataclass
class Parameter:
    """One model parameter.

    Parameters
    ----------
    name
        Identifier, e.g. ``"Cz_alpha"`` or ``"omega_1"``.
    value
        Current (nominal or true) value in SI / per-radian units.
    unit
        Unit of ``value``, for tables and plots.
    free
        Whether estimators estimate it (``True``) or hold it at ``value``.
    lower, upper
        Bounds respected by every estimator (``-inf``/``inf`` when unbounded).
    prior
        Optional :class:`~aeframe.core.priors.Prior`; Bayesian estimators require a proper one for every
        free parameter (a uniform prior on finite bounds is used when none is given).
    description
        Human-readable meaning.
    """

    name: str
    value: float
    unit: str = "1"
    free: bool = False
    lower: float = -math.inf
    upper: float = math.inf
    prior: Prior | None = None
    description: str = ""

    def __setattr__(self, name: str, value) -> None:
        object.__setattr__(self, name, value)
        # after the assignment: a reader never pairs a new version with the old value
        for owner in self.__dict__.get("_owners", ()):
            owner._version += 1

    def __getstate__(self) -> dict:
        d = dict(self.__dict__)
        d.pop("_owners", None)       # the owning sets re-attach themselves when unpickled
        return d

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)

    def __post_init__(self) -> None:
        self.value = float(self.value)
        if not math.isfinite(self.value):
            raise ParameterError(f"value {self.value!r} is not finite", field=self.name,
                                 fix="give a finite number")
        if not self.lower < self.upper:
            raise ParameterError(f"lower bound {self.lower} is not below upper bound {self.upper}",
                                 field=self.name, fix="swap or widen the bounds")
        if not self.lower <= self.value <= self.upper:
            raise ParameterError(
                f"value {self.value} lies outside its bounds [{self.lower}, {self.upper}]",
                field=self.name, fix="move the value inside the bounds or widen them")


class ParameterSet:
    """Ordered collection of :class:`Parameter` with a free/fixed split.

    The *full vector* holds every parameter in declaration order (what a model assembles from);
    ``theta`` holds only the free ones (what estimators see).
    """

    def __init__(self, parameters: Iterable[Parameter] = ()) -> None:
        self._params: dict[str, Parameter] = {}
        self._version = 0
        for p in parameters:
            self.add(p)

    @property
    def version(self) -> int:
        """Changes on every edit of a member parameter and every :meth:`add`, so caches of
        derived state (``Model._linearization``) can tell in O(1) that nothing changed."""
        return self._version

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        for p in self._params.values():
            p.__dict__.setdefault("_owners", weakref.WeakSet()).add(self)

    # -- container protocol -------------------------------------------------------------------
    def add(self, p: Parameter) -> None:
        if p.name in self._params:
            raise ParameterError("declared twice", field=p.name, fix="give each parameter a unique name")
        self._params[p.name] = p
        p.__dict__.setdefault("_owners", weakref.WeakSet()).add(self)
        self._version += 1

    def __getitem__(self, name: str) -> Parameter:
        try:
            return self._params[name]
        except KeyError:
            raise ParameterError(
                "unknown parameter", field=name,
                fix=f"use one of: {', '.join(self._params)}") from None

    def __contains__(self, name: object) -> bool:
        return name in self._params

    def __iter__(self) -> Iterator[Parameter]:
        return iter(self._params.values())

    def __len__(self) -> int:
        return len(self._params)

    def copy(self) -> ParameterSet:
        return ParameterSet(replace(p) for p in self)

    # -- views ----------------------------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        return list(self._params)

    @property
    def free_names(self) -> list[str]:
        return [p.name for p in self if p.free]

    @property
    def free_index(self) -> np.ndarray:
        """Positions of the free parameters in the full vector."""
        return np.array([i for i, p in enumerate(self) if p.free], dtype=int)

    def full_vector(self) -> np.ndarray:
        return np.array([p.value for p in self], dtype=float)

    @property
    def theta(self) -> np.ndarray:
        return np.array([p.value for p in self if p.free], dtype=float)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        free = [p for p in self if p.free]
        return (np.array([p.lower for p in free], dtype=float),
                np.array([p.upper for p in free], dtype=float))

    @property
    def units(self) -> dict[str, str]:
        return {p.name: p.unit for p in self}

    # -- editing --------------------------------------------------------------------------------
    def set_free(self, names: Iterable[str], free: bool = True) -> None:
        for n in names:
            self[n].free = free

    def set_values(self, values: dict[str, float]) -> None:
        for n, v in values.items():
            p = self[n]
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise ParameterError(f"value {v!r} is not a number", field=n,
                                     fix="give a plain number") from None
            if not p.lower <= v <= p.upper:
                raise ParameterError(f"value {v} outside bounds [{p.lower}, {p.upper}]", field=n,
                                     fix="choose a value inside the bounds")
            p.value = v

    def set_theta(self, theta: np.ndarray) -> None:
        theta = np.asarray(theta, dtype=float)
        free = [p for p in self if p.free]
        if theta.shape != (len(free),):
            raise ParameterError(f"theta has shape {theta.shape}, expected ({len(free)},)",
                                 field="theta", fix="pass one value per free parameter")
        for p, v in zip(free, theta, strict=True):
            p.value = float(v)

    def table(self) -> str:
        """Plain-text table of all parameters."""
        rows = [f"{'name':<18} {'value':>14} {'unit':<10} {'free':<5} {'bounds'}"]
        for p in self:
            rows.append(f"{p.name:<18} {p.value:>14.6g} {p.unit:<10} {'yes' if p.free else 'no':<5} "
                        f"[{p.lower:g}, {p.upper:g}]")
        return "\n".join(rows)


def rigid_derivative_names() -> list[str]:
    """The six short-period stability and control derivatives, in Table 1's order."""
    return ["Cz_alpha", "Cz_q", "Cz_delta", "Cm_alpha", "Cm_q", "Cm_delta"]


RIGID_DERIVATIVES = tuple(rigid_derivative_names())
