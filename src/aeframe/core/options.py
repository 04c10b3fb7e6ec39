"""The parameter options every model takes, applied in one place.

``free`` (only these estimated), ``fixed`` (held), ``bounds`` ``{name: (lower, upper)}``,
``values`` (start values, applied after the bounds so that a start may lie inside new, tighter
bounds) and ``priors`` ``{name: Prior}``: linear modal models
(:class:`~aeframe.aero.modal.ModalModel`) and nonlinear ones
(:meth:`~aeframe.core.nonlinear.NonlinearModel.configure`) apply them through
:func:`apply_parameter_options`, so the same option means the same thing, and fails with the
same named error, on every model.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from .errors import ParameterError
from .names import name_list
from .parameters import ParameterSet
from .priors import Prior

__all__ = ["apply_parameter_options", "bound_pair", "parameter_names"]


def parameter_names(v: Any, field: str) -> list[str]:
    """A parameter-name list from a name or an iterable of names (a named error otherwise)."""
    return name_list(v, field, f"e.g. {field}=['Cz_alpha', 'Cm_q']",
                     what="a parameter name or a list of names", error=ParameterError)


def bound_pair(name: str, b: Any) -> tuple[float, float]:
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


def apply_parameter_options(ps: ParameterSet, *, free: Any = None, fixed: Any = None,
                            values: Mapping[str, float] | None = None,
                            bounds: Mapping[str, Any] | None = None,
                            priors: Mapping[str, Any] | None = None) -> None:
    """Apply the model options to the parameter set ``ps`` (see the module).

    A start value outside the new bounds of its parameter (the model's own or the one given) is
    refused rather than clipped: bounds that exclude the starting value are usually a sign
    mistake (``Cz_alpha`` in (0, 1)), and a silently moved start would hide it.

    Raises
    ------
    ParameterError
        Unknown names, a name both free and fixed, nothing left free, a bad bounds pair, a
        start value outside its bounds, a mapping option given as something else, a prior that
        is not an aeframe :class:`~aeframe.core.priors.Prior`.
    """
    fr = None if free is None else parameter_names(free, "free")
    fx = None if fixed is None else parameter_names(fixed, "fixed")
    if fr is not None and fx is not None and set(fr) & set(fx):
        raise ParameterError(f"{sorted(set(fr) & set(fx))} listed both as free and as fixed",
                             field="fixed", fix="name each parameter in one list")
    if fr is not None:
        for n in fr:
            ps[n]                           # unknown names: a named error before any change
        ps.set_free(ps.names, False)
        ps.set_free(fr, True)
    if fx is not None:
        ps.set_free(fx, False)
        if not ps.free_names:
            raise ParameterError(f"fixed = {fx} leaves no parameter to estimate",
                                 field="fixed", fix="fix fewer parameters (or free= others)")
    examples = {"bounds": "{'Cz_alpha': (-10, 0)}", "values": "{'Cz_alpha': -3.0}",
                "priors": "{'Cz_alpha': aeframe.Normal(-2.9, 0.5)}"}
    for what, arg in (("bounds", bounds), ("values", values), ("priors", priors)):
        if arg is not None and not isinstance(arg, Mapping):
            raise ParameterError(f"{what} must be a mapping name -> ..., got "
                                 f"{type(arg).__name__}", field=what,
                                 fix=f"e.g. {what}={examples[what]}")
    for name, b in (bounds or {}).items():
        lo, hi = bound_pair(name, b)
        p = ps[name]
        p.lower, p.upper = lo, hi
    if values:
        ps.set_values(dict(values))
    for name in bounds or {}:
        p = ps[name]
        if not p.lower <= p.value <= p.upper:
            raise ParameterError(f"value {p.value} outside the new bounds [{p.lower}, {p.upper}]",
                                 field=name, fix="widen the bounds, or give a start value inside "
                                                 f"them (values={{'{name}': ...}})")
    for name, prior in (priors or {}).items():
        if not isinstance(prior, Prior):
            raise ParameterError(f"prior {prior!r} is not an aeframe Prior", field=f"priors.{name}",
                                 fix="use aeframe.Normal/Uniform/LogNormal (in a study spec: "
                                     "{kind = \"normal\", mean = .., std = ..})")
        ps[name].prior = prior
