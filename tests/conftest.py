"""Shared fixtures: a tiny made-up aircraft whose numbers are written here, not taken from c2/c3.

The numbers are deliberately unlike the shipped example aircraft (whose modal data are
preliminary and will be recalibrated), so every reference a test computes from them is
independent of the shipped data. Tests that need the numbers themselves use ``tiny_spec``;
``aircraft_toml`` turns a spec into the TOML text :func:`aeframe.parse_aircraft` reads.
"""

from __future__ import annotations

import copy
import importlib.util
import os
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

import aeframe

# Two strongly coupled modes with every eta-dot term non-zero, so no entry of Eqs. (1)-(2) is
# exercised only by a zero.
TINY_SPEC: dict = {
    "name": "tiny",
    "flight": {"airspeed": (100.0, "m/s"), "density": (1.2, "kg/m^3"), "gravity": (9.81, "m/s^2")},
    "mass": {"mass": (20000.0, "kg"), "pitch_inertia": (1.5e5, "kg*m^2")},
    "geometry": {"wing_area": (50.0, "m^2"), "chord": (3.0, "m")},
    "derivatives": {"Cz_alpha": -4.5, "Cz_q": -8.0, "Cz_delta": -0.6,
                    "Cm_alpha": -0.9, "Cm_q": -15.0, "Cm_delta": -1.8},
    "modes": [
        {"name": "wing bending", "omega": (15.0, "rad/s"), "zeta": 0.03,
         "generalized_mass": (2.0e4, "kg*m^2"),
         "Cz_eta": 0.4, "Cz_etadot": 0.05, "Cm_eta": 0.3, "Cm_etadot": 0.02,
         "C_alpha": -0.6, "C_q": -1.5, "C_delta": -0.3,
         "C_eta": [-0.3, 0.1], "C_etadot": [-0.6, 0.05]},
        {"name": "fuselage bending", "omega": (25.0, "rad/s"), "zeta": 0.02,
         "generalized_mass": (1.2e4, "kg*m^2"),
         "Cz_eta": -0.25, "Cz_etadot": -0.03, "Cm_eta": 0.2, "Cm_etadot": 0.04,
         "C_alpha": 0.3, "C_q": 0.8, "C_delta": 0.2,
         "C_eta": [0.15, -0.4], "C_etadot": [0.08, -0.5]},
    ],
}


def flight_data_dir() -> Path:
    """The shared flight recordings: ``$AEFRAME_FLIGHT_DATA``, else the first
    ``shared/data/flight`` above the project (a clone in /work/main or a worktree deeper down)."""
    env = os.environ.get("AEFRAME_FLIGHT_DATA")
    if env:
        return Path(env)
    for parent in Path(__file__).resolve().parents:
        cand = parent / "shared" / "data" / "flight"
        if cand.is_dir():
            return cand
    return Path(__file__).resolve().parents[2] / "shared" / "data" / "flight"


FLIGHT = flight_data_dir()
EXAMPLES_DIR = Path(__file__).resolve().parents[1] / "examples"


def load_example(name: str) -> ModuleType:
    """Run ``examples/<name>.py`` as a fresh module (its ``__main__`` block not executed) and
    return it: the tests call the example's functions as a user's script would."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES_DIR / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _fmt(v) -> str:
    if isinstance(v, tuple):
        return f'{{ value = {_fmt(v[0])}, unit = "{v[1]}" }}'
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(float(v)) if isinstance(v, float) else repr(v)


def aircraft_toml(spec: dict) -> str:
    """Serialize a spec like :data:`TINY_SPEC` to aircraft TOML (quantities as (value, unit))."""
    tables = ("flight", "mass", "geometry", "derivatives", "modes", "sensors", "model")
    lines = [f"{k} = {_fmt(v)}" for k, v in spec.items() if k not in tables]
    for sec in ("flight", "mass", "geometry", "derivatives", "model"):
        if sec in spec:
            lines += ["", f"[{sec}]"] + [f"{k} = {_fmt(v)}" for k, v in spec[sec].items()]
    for arr in ("modes", "sensors"):
        for item in spec.get(arr, []):
            lines += ["", f"[[{arr}]]"] + [f"{k} = {_fmt(v)}" for k, v in item.items()]
    return "\n".join(lines) + "\n"


def one_mode_spec() -> dict:
    """TINY_SPEC reduced to its first mode (coupling lists shortened to one entry)."""
    spec = copy.deepcopy(TINY_SPEC)
    spec["name"] = "tiny1"
    spec["modes"] = spec["modes"][:1]
    spec["modes"][0]["C_eta"] = spec["modes"][0]["C_eta"][:1]
    spec["modes"][0]["C_etadot"] = spec["modes"][0]["C_etadot"][:1]
    return spec


@pytest.fixture
def tiny_spec() -> dict:
    """A fresh, editable copy of the two-mode spec."""
    return copy.deepcopy(TINY_SPEC)


@pytest.fixture
def tiny1_spec() -> dict:
    return one_mode_spec()


@pytest.fixture
def to_toml() -> Callable[[dict], str]:
    return aircraft_toml


@pytest.fixture
def tiny() -> aeframe.Aircraft:
    """The two-mode made-up aircraft."""
    return aeframe.parse_aircraft(aircraft_toml(TINY_SPEC), source="tiny.toml")


@pytest.fixture
def tiny1() -> aeframe.Aircraft:
    """The one-mode made-up aircraft."""
    return aeframe.parse_aircraft(aircraft_toml(one_mode_spec()), source="tiny1.toml")


@pytest.fixture(scope="session")
def c2() -> aeframe.Aircraft:
    return aeframe.load_aircraft("c2")


@pytest.fixture(scope="session")
def omega() -> np.ndarray:
    """A grid spanning the short period and every elastic mode."""
    return np.logspace(-1, 2, 120)
