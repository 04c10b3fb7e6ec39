"""Minimal unit handling for input files: every quantity is converted to SI on load.

Only the units an aircraft or flight-data file plausibly uses are known; an unknown unit is an
error naming the unit and the known alternatives (never a silent pass-through).
"""

from __future__ import annotations

import math

FT = 0.3048
LB = 0.45359237
SLUG = 14.593902937206364
G0 = 9.80665

#: dimension -> {unit spelling: factor to SI}
UNITS: dict[str, dict[str, float]] = {
    "speed": {"m/s": 1.0, "ft/s": FT, "kt": 1852.0 / 3600.0, "km/h": 1.0 / 3.6},
    "mass": {"kg": 1.0, "slug": SLUG, "lb": LB},
    "length": {"m": 1.0, "ft": FT},
    "area": {"m^2": 1.0, "ft^2": FT**2},
    "inertia": {"kg*m^2": 1.0, "slug*ft^2": SLUG * FT**2},
    "density": {"kg/m^3": 1.0, "slug/ft^3": SLUG / FT**3},
    "angular_rate": {"rad/s": 1.0, "deg/s": math.pi / 180.0, "Hz": 2.0 * math.pi},
    "acceleration": {"m/s^2": 1.0, "ft/s^2": FT, "g": G0},
    "angular_acceleration": {"rad/s^2": 1.0, "deg/s^2": math.pi / 180.0},
    "angle": {"rad": 1.0, "deg": math.pi / 180.0},
    "force": {"N": 1.0, "kN": 1e3, "lbf": LB * G0},
    "pressure": {"Pa": 1.0, "kPa": 1e3, "lbf/ft^2": LB * G0 / FT**2, "psf": LB * G0 / FT**2},
    "dimensionless": {"1": 1.0, "-": 1.0, "1/rad": 1.0, "": 1.0},
}


def to_si(value: float, unit: str, dimension: str) -> float:
    """Convert ``value`` in ``unit`` to SI for the given physical ``dimension``.

    Raises
    ------
    KeyError
        If the unit is not known for that dimension; the message lists the known units. Callers
        turn this into an :class:`~aeframe.core.errors.InputError` naming the file and field.
    """
    table = UNITS[dimension]
    key = unit.strip().replace(" ", "").replace("²", "^2").replace("³", "^3").replace("·", "*")
    if key not in table:
        raise KeyError(f"unknown {dimension} unit '{unit}'; known: {', '.join(repr(u) for u in table)}")
    return float(value) * table[key]
