"""Control effectors of an aircraft file (``[controls]``) and the field readers every table of
the file shares (numbers, quantities with units, arrays of tables).

Split from :mod:`aeframe.aero.aircraft` for size; :func:`parse_controls` is called by its
parser, and the names below are re-exported there.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.units import UNITS, to_si

#: the single control of a file without a [controls] table (the note's elevator)
DEFAULT_CONTROL = "delta"
#: keys of one effector's table in [controls]
_CONTROL_KEYS = {"description", "limits", "Cz", "Cm", "Cx", "Ceta"}
#: names an effector may not take: the model's other variables and channels (a parameter name
#: ``Cz_<name>`` or an input ``<name>`` would collide with them)
RESERVED_CONTROL_NAMES = frozenset({"alpha", "q", "eta", "etadot", "V", "theta", "const", "time",
                                    "a_z", "a_x", "q_dot", "0"})
#: an effector name: letters/digits in ``_``-separated words that start with a letter (no word
#: of digits only: parameter names carry mode numbers as such words)
_CONTROL_NAME = re.compile(r"[A-Za-z][A-Za-z0-9]*(?:_[A-Za-z][A-Za-z0-9]*)*")



@dataclass
class Control:
    """One control effector: its name (the model input and record channel), a description and
    its deflection limits ``(min, max)`` in rad (``-inf, inf`` when the file states none)."""

    name: str
    description: str = ""
    limits: tuple[float, float] = (-math.inf, math.inf)

    @property
    def has_limits(self) -> bool:
        return bool(np.all(np.isfinite(self.limits)))



def parse_controls(doc: Any, n: int, derivatives: dict[str, float], err
                    ) -> tuple[list[Control], dict[str, np.ndarray]]:
    """The ``[controls]`` table: one ``[controls.<name>]`` table per effector with its ``Cz``,
    ``Cm`` (``Cx`` optional, default 0; written into ``derivatives`` as ``Cz_<name>`` ...),
    ``Ceta`` (its generalized force on each of the ``n`` modes), ``limits`` and
    ``description``. Returns the controls and ``{name: Ceta}``."""
    if not isinstance(doc, dict) or not doc:
        raise err("must be a table of effector tables", "controls",
                  "write each effector as [controls.<name>] with Cz, Cm and Ceta (one per mode)")
    controls, forces = [], {}
    for name, tab in doc.items():
        pre = f"controls.{name}"
        if not _CONTROL_NAME.fullmatch(name) or name in RESERVED_CONTROL_NAMES \
                or {"eta", "etadot"} & set(name.split("_")):
            raise err(f"effector name {name!r} is not usable as an input and parameter name",
                      pre, "use letters, digits and '_' (words starting with a letter, e.g. bf, "
                           f"wf_in), not one of {sorted(RESERVED_CONTROL_NAMES)}")
        if not isinstance(tab, dict):
            raise err("must be a table", pre, f"write it as [{pre}] with Cz, Cm and Ceta")
        extra = set(tab) - _CONTROL_KEYS
        if extra:
            raise err(f"unknown key(s) {sorted(extra)}", f"{pre}.{sorted(extra)[0]}",
                      f"allowed effector keys are {sorted(_CONTROL_KEYS)}")
        for k in ("Cz", "Cm", "Cx"):
            if k in tab:
                derivatives[f"{k}_{name}"] = _number(tab[k], f"{pre}.{k}", err)
            elif k != "Cx":
                raise err("missing", f"{pre}.{k}", f"add {k} = <value per rad> (the effector's "
                          f"{'force' if k == 'Cz' else 'moment'} derivative {k}_{name})")
        v = tab.get("Ceta", [] if n == 0 else None)
        if v is None:
            raise err("missing", f"{pre}.Ceta", f"add Ceta = [...]: the effector's generalized "
                      f"force coefficient on each of the {n} modes, in mode order")
        if (not isinstance(v, list) or len(v) != n
                or not all(isinstance(e, int | float) and not isinstance(e, bool) for e in v)):
            raise err(f"must be a list of {n} numbers (one per mode)", f"{pre}.Ceta",
                      f"give the generalized force coefficient on each of the {n} modes")
        forces[name] = np.array(v, dtype=float)
        if not np.all(np.isfinite(forces[name])):
            raise err("contains a non-finite number", f"{pre}.Ceta", "use finite numbers")
        desc = tab.get("description", "")
        if not isinstance(desc, str):
            raise err("must be a string", f"{pre}.description", "quote it")
        limits = (-math.inf, math.inf)
        if "limits" in tab:
            lim = tab["limits"]
            fix = 'write limits = { min = -20.0, max = 20.0, unit = "deg" }'
            if not isinstance(lim, dict) or set(lim) != {"min", "max", "unit"}:
                raise err("must be a table with min, max and unit", f"{pre}.limits", fix)
            lo, hi = (_quantity({"value": lim[k], "unit": lim["unit"]}, "angle", False,
                                f"{pre}.limits.{k}", err) for k in ("min", "max"))
            if not lo < hi:
                raise err(f"min {lim['min']} is not below max {lim['max']}", f"{pre}.limits", fix)
            limits = (lo, hi)
        controls.append(Control(name, desc, limits))
    return controls, forces


def _tables(doc: Any, section: str, item: str, allowed: set[str], required: set[str] | tuple,
            err) -> list[tuple[int, str, dict]]:
    """The ``[[section]]`` tables of an aircraft file as ``(number, "section[number]", table)``,
    each checked for unknown and missing keys (named errors with the fix)."""
    if not isinstance(doc, list) or not all(isinstance(m, dict) for m in doc):
        raise err("must be an array of tables", section,
                  f"write each {item} as a [[{section}]] table")
    out = []
    for i, table in enumerate(doc, start=1):
        pre = f"{section}[{i}]"
        extra = set(table) - allowed
        if extra:
            raise err(f"unknown key(s) {sorted(extra)}", f"{pre}.{sorted(extra)[0]}",
                      f"allowed {item} keys are {sorted(allowed)}")
        for k in required:
            if k not in table:
                raise err("missing", f"{pre}.{k}", f"add {k} to {item} {i}")
        out.append((i, pre, table))
    return out


def _number(v: Any, fld: str, err) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise err(f"must be a number, got {type(v).__name__} {v!r}", fld, "give a plain number")
    try:
        x = float(v)
    except OverflowError:             # an integer beyond any float (10**400)
        x = math.inf
    if not math.isfinite(x):
        raise err(f"must be finite, got {v:.6g}" if isinstance(v, float) else
                  "must be finite, got a number too large for a float", fld,
                  "give a finite number")
    return x


def _quantity(v: Any, dim: str, positive: bool, fld: str, err) -> float:
    units = list(UNITS[dim])
    if not isinstance(v, dict):
        raise err(f"must state its unit, got {v!r}", fld,
                  f"write {{ value = {v!r}, unit = \"{units[0]}\" }} (units: {', '.join(units)})")
    extra = set(v) - {"value", "unit"}
    if extra or "value" not in v or "unit" not in v:
        raise err("must be a table with exactly 'value' and 'unit'", fld,
                  f"write {{ value = ..., unit = \"{units[0]}\" }}")
    value = _number(v["value"], f"{fld}.value", err)
    if not isinstance(v["unit"], str):
        raise err("unit must be a string", f"{fld}.unit", f"use one of {units}")
    try:
        si = to_si(value, v["unit"], dim)
    except KeyError as exc:
        raise err(str(exc.args[0]), f"{fld}.unit", f"use one of {units}") from None
    if positive and not si > 0:
        raise err(f"must be > 0, got {value} {v['unit']}", fld, "give a positive value")
    return si
