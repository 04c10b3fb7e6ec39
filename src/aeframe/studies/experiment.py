"""A planned manoeuvre (:class:`Experiment`): aircraft, input, length, sample rate, sensor noise;
the defaults a design starts from (:func:`default_models`, :func:`default_band`,
:data:`TYPICAL_NOISE_STD`). Used by :mod:`aeframe.studies.design` (the prediction) and
:mod:`aeframe.studies.input_design` (the optimization)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..aero.aircraft import Aircraft, load_aircraft
from ..core.errors import InputError

#: sensor noise of a typical flight-test installation, channel units (rad, rad/s, g): 0.06 deg,
#: 0.06 deg/s, 5 mg (the order of the HFB-320 and ATTAS records' residual noise)
TYPICAL_NOISE_STD: dict[str, float] = {"alpha": 1e-3, "q": 1e-3, "a_z": 5e-3, "theta": 1e-3,
                                       "q_dot": 5e-3, "V": 0.1, "a_x": 5e-3}



def default_models(aircraft: Aircraft) -> dict[str, dict[str, Any]]:
    """The four fidelities of the note: full, truncated (the lower half of the modes, at least
    one), residualized (every mode quasi-static) and rigid."""
    n = aircraft.n_modes
    out: dict[str, dict[str, Any]] = {"full": {}}
    if n >= 2:
        out["truncated"] = {"keep": list(range(1, max(1, n // 2) + 1))}
    if n >= 1:
        out["residualized"] = {}
    out["rigid"] = {}
    return out


@dataclass
class Experiment:
    """A planned manoeuvre.

    Parameters
    ----------
    aircraft
        Built-in name, TOML path or :class:`~aeframe.aero.aircraft.Aircraft`.
    input
        What the flight computer plays: an input design spec of
        :func:`aeframe.signals.inputs.design_input` (``"3211"``, ``{"kind": "multisine", ...}``,
        a list played in sequence), an array of samples (rad), or ``None`` for the default: a
        Schroeder multisine over :func:`default_band`, ``amplitude_deg`` peak (an ``"oms"`` spec
        gives the phase-optimized one; see docs/design.md for what the prediction of fd-mle
        does on it).
    duration
        Record length, s (the input is zero after it ends).
    sample_rate
        Samples per second.
    noise_std
        Sensor noise std per output channel in channel units (rad, rad/s, g); channels not given
        take :data:`TYPICAL_NOISE_STD`.
    amplitude_deg
        Peak deflection of the default input, deg: one value, or ``{effector: deg}``; also the
        amplitude of a named design (``"3211"``, ``{"kind": "doublet"}``) that gives none of
        its own (a spec's ``amplitude`` is in rad, as everywhere in input specs).
    effectors
        The effectors the manoeuvre moves (default: every control of the aircraft); the others
        stay at trim. With several, the default input is a set of orthogonal phase-optimized
        multisines (:func:`aeframe.signals.oms.orthogonal_multisines`), one per effector.
    band
        ``(omega_min, omega_max)`` of the default multisine, rad/s (default :func:`default_band`).
    turbulence
        Not modelled by the prediction (a named error): see the module docstring.
    """

    aircraft: Any = "c2"
    input: Any = None
    duration: float = 30.0
    sample_rate: float = 50.0
    noise_std: Mapping[str, float] | None = None
    amplitude_deg: Any = 2.0
    band: tuple[float, float] | None = None
    turbulence: Mapping[str, float] | None = None
    effectors: Sequence[str] | None = None

    def __post_init__(self) -> None:
        self.aircraft = load_aircraft(self.aircraft)
        controls = self.controls
        if self.effectors is None:
            self.effectors = list(controls)
        else:
            bad = [e for e in self.effectors if e not in controls]
            if bad or not list(self.effectors):
                raise InputError(f"unknown effector(s) {bad} of aircraft {self.aircraft.name}"
                                 if bad else "no effector to move", field="design.effectors",
                                 fix=f"choose from {controls}")
            self.effectors = list(self.effectors)
        amps = (self.amplitude_deg if isinstance(self.amplitude_deg, Mapping)
                else dict.fromkeys(self.effectors, self.amplitude_deg))
        bad = [e for e in amps if e not in self.effectors]
        if bad:
            raise InputError(f"amplitude for effector(s) {bad} the manoeuvre does not move",
                             field="design.amplitude_deg", fix=f"give it for {self.effectors}")
        for e in self.effectors:
            v = amps.get(e)
            try:
                ok = math.isfinite(float(v)) and float(v) > 0      # type: ignore[arg-type]
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise InputError(f"amplitude_deg of {e!r} must be a positive number, got {v!r}",
                                 field="design.amplitude_deg",
                                 fix="give the effector's peak deflection, e.g. 2")
        self.amplitudes = {e: float(amps[e]) for e in self.effectors}
        for c in getattr(self.aircraft, "controls", []):
            if c.name in self.amplitudes and c.has_limits and \
                    np.deg2rad(self.amplitudes[c.name]) > max(abs(c.limits[0]), abs(c.limits[1])):
                raise InputError(f"amplitude_deg {self.amplitudes[c.name]:g} of {c.name!r} is "
                                 f"beyond its limits {np.rad2deg(c.limits).round(6).tolist()} deg "
                                 "(the aircraft file's [controls] limits)",
                                 field="design.amplitude_deg",
                                 fix=f"give at most {np.rad2deg(max(map(abs, c.limits))):.4g} deg")
        for name in ("duration", "sample_rate"):
            v = getattr(self, name)
            try:
                ok = math.isfinite(float(v)) and float(v) > 0
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise InputError(f"{name} must be a positive number, got {v!r}",
                                 field=f"design.{name}",
                                 fix={"duration": "e.g. duration=30",
                                      "sample_rate": "e.g. sample_rate=50"}[name])
        if self.turbulence:
            raise InputError("the prediction does not model turbulence: its white bounds would "
                             "be optimistic on a turbulent record", field="design.turbulence",
                             fix="predict without turbulence and read the post-flight coloured "
                                 "bounds; or run a Monte-Carlo study with turbulence")
        nyquist = np.pi * float(self.sample_rate)
        if self.band is not None:
            lo, hi = (float(b) for b in self.band)
            if not (0 < lo < hi):
                raise InputError(f"band must be 0 < low < high rad/s, got {self.band}",
                                 field="design.band", fix="e.g. band=(0.5, 30)")
            if hi >= nyquist:
                raise InputError(f"band's upper edge {hi:g} rad/s is at or above the Nyquist "
                                 f"frequency {nyquist:.4g} rad/s of {self.sample_rate:g} Hz",
                                 field="design.band",
                                 fix=f"lower it below {nyquist / 2:.4g} rad/s or raise sample_rate")
            if lo < 2 * np.pi / float(self.duration) * (1 - 1e-9):
                raise InputError(f"duration {self.duration:g} s is too short for the band's lower "
                                 f"edge {lo:g} rad/s: its fundamental is "
                                 f"{2 * np.pi / float(self.duration):.4g} rad/s",
                                 field="design.duration",
                                 fix=f"lengthen it to >= {2 * np.pi / lo:.4g} s or raise the band")

    @property
    def controls(self) -> list[str]:
        """Every control effector of the aircraft, in its order."""
        return [c.name for c in getattr(self.aircraft, "controls", [])] or ["delta"]

    @property
    def dt(self) -> float:
        return 1.0 / float(self.sample_rate)

    def noise_for(self, channel: str) -> float | None:
        """The planned noise std of ``channel``: given, else that of its base channel for a
        sensor at a station (``a_z@tip``), else :data:`TYPICAL_NOISE_STD`."""
        noise = self.noise
        if channel in noise:
            return noise[channel]
        return noise.get(channel.split("@")[0])

    def check_noise_channels(self, outputs: Sequence[str]) -> None:
        """An :class:`InputError` if ``noise_std`` names a channel that none of ``outputs`` (the
        planned record's channels) is or is a sensor of (``a_z`` covers ``a_z@tip``): a typo
        (``a_zz``) would otherwise leave that channel at the typical noise, silently."""
        bases = {o.split("@")[0] for o in outputs}
        unknown = [str(k) for k in dict(self.noise_std or {})
                   if str(k) not in outputs and str(k) not in bases]
        if unknown:
            raise InputError(f"noise_std names channel(s) {unknown} the planned record of "
                             f"{self.aircraft.name} does not have", field=f"design.noise_std."
                             f"{unknown[0]}", fix=f"give the noise of its channels {list(outputs)}"
                                                  " (a base channel such as a_z covers its "
                                                  "sensors a_z@...)")

    @property
    def noise(self) -> dict[str, float]:
        out = dict(TYPICAL_NOISE_STD)
        for k, v in dict(self.noise_std or {}).items():
            try:
                ok = math.isfinite(float(v)) and float(v) > 0
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise InputError(f"noise_std[{k!r}] must be a positive number, got {v!r}",
                                 field=f"design.noise_std.{k}",
                                 fix="give the sensor's noise std in channel units (rad, rad/s, g)")
            out[str(k)] = float(v)
        return out

    def input_samples(self) -> np.ndarray:
        """The planned input, rad, one sample per ``dt`` over ``duration``: shape ``(N,)`` for
        one effector, ``(N, m)`` (the aircraft's controls in order; unmoved ones zero) for
        several."""
        from ..signals.inputs import design_input, multisine
        n = int(round(float(self.duration) * float(self.sample_rate)))
        if len(self.controls) > 1:
            return self._multi_input_samples(n)
        if self.input is None:      # a Schroeder multisine over the band
            lo, hi = self.band or default_band(self.aircraft, float(self.duration),
                                               float(self.sample_rate))
            u = multisine(self.dt, lo, hi, float(self.duration),
                          amplitude=np.deg2rad(self.amplitudes[self.controls[0]]))
        elif isinstance(self.input, np.ndarray) or (
                isinstance(self.input, list | tuple) and self.input
                and all(np.isscalar(v) for v in self.input)):
            u = np.asarray(self.input, dtype=float).ravel()
            if not np.all(np.isfinite(u)):
                raise InputError("the planned input contains NaN or inf", field="design.input",
                                 fix="give finite samples in rad")
        else:       # a named design: its peak is amplitude_deg unless the spec gives one
            u, _ = design_input(_with_amplitude(self.input, np.deg2rad(
                self.amplitudes[self.controls[0]])), self.dt)
        if not np.any(u != 0):
            raise InputError("the planned input never moves the effector", field="design.input",
                             fix="give a non-zero amplitude")
        return self._within_limits(np.r_[u, np.zeros(max(0, n - u.size))][:n])

    def _within_limits(self, u: np.ndarray) -> np.ndarray:
        """``u`` (the controls in order), or an :class:`InputError` naming the first effector
        it drives beyond the aircraft file's ``[controls]`` limits: the surface would saturate,
        and the prediction would be for a manoeuvre it cannot fly."""
        U = u.reshape(u.shape[0], -1)
        for j, c in enumerate(getattr(self.aircraft, "controls", [])[:U.shape[1]]):
            lo, hi = c.limits
            if c.has_limits and (U[:, j].min() < lo - 1e-12 or U[:, j].max() > hi + 1e-12):
                raise InputError(f"the planned input drives {c.name!r} to "
                                 f"[{np.rad2deg(U[:, j].min()):.4g}, "
                                 f"{np.rad2deg(U[:, j].max()):.4g}] deg, beyond its limits "
                                 f"[{np.rad2deg(lo):.4g}, {np.rad2deg(hi):.4g}] deg",
                                 field="design.input",
                                 fix="lower the amplitude, or give an input within the limits")
        return u

    def _multi_input_samples(self, n: int) -> np.ndarray:
        from ..signals.multi_input import effector_inputs
        from ..signals.oms import orthogonal_multisines
        if self.input is None:      # orthogonal phase-optimized multisines, one per effector
            lo, hi = self.band or default_band(self.aircraft, float(self.duration),
                                               float(self.sample_rate))
            d = orthogonal_multisines(list(self.effectors or []), float(self.duration), self.dt,
                                      lo, hi, amplitude_deg=self.amplitudes, seed=0)
            moved = np.asarray(d.u, dtype=float)
            u = np.zeros((moved.shape[0], len(self.controls)))
            for j, e in enumerate(self.effectors or []):
                u[:, self.controls.index(e)] = moved[:, j]
        else:
            u = np.asarray(effector_inputs(self.input, self.controls, self.dt, None)[0], dtype=np.float64)
        if not np.all(np.isfinite(u)) or not np.any(u != 0):
            raise InputError("the planned input is not finite or never moves an effector",
                             field="design.input", fix="give finite, non-zero samples in rad")
        out = np.zeros((n, u.shape[1]))
        out[:min(n, u.shape[0])] = u[:n]
        return self._within_limits(out)

    def to_dict(self) -> dict[str, Any]:
        return {"aircraft": self.aircraft.name, "duration": float(self.duration),
                "sample_rate": float(self.sample_rate), "effectors": list(self.effectors or []),
                "amplitude_deg": dict(self.amplitudes),
                "band": list(self.band) if self.band is not None else None}


def default_band(aircraft: Aircraft, duration: float, sample_rate: float) -> tuple[float, float]:
    """The band a multisine must cover to see the short period and every elastic mode: from the
    second harmonic of the record (or 0.3 rad/s) to 1.3 times the highest mode frequency, below a
    quarter of the sampling frequency (rad/s)."""
    w_modes = [m.omega for m in aircraft.modes] or [10.0]
    hi = min(1.3 * max(w_modes), 0.5 * np.pi * sample_rate)
    lo = max(2 * 2 * np.pi / duration, 0.3)
    if lo >= hi:
        raise InputError(f"no band fits: {lo:.3g} to {hi:.3g} rad/s", field="design.duration",
                         fix="lengthen the record or raise the sample rate")
    return lo, hi


def _with_amplitude(spec: Any, rad: float) -> Any:
    """An input design spec (a name, a mapping, or a sequence of them) with ``amplitude`` (rad)
    where a part gives none: without it :func:`~aeframe.signals.inputs.design_input` would use
    its unit default, 1 rad (57 deg), and the prediction would be for a manoeuvre nobody flies."""
    if isinstance(spec, str):
        return {"kind": spec, "amplitude": rad}
    if isinstance(spec, Mapping):
        return dict(spec) if "amplitude" in spec else {**spec, "amplitude": rad}
    return [_with_amplitude(s, rad) for s in spec]
