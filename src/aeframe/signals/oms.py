r"""Orthogonal phase-optimized multisines (OMS) for several control effectors at once.

Morelli's method (E. A. Morelli, "Multiple input design for real-time parameter estimation in the
frequency domain", IFAC SYSID 2003; SIDPAC's ``mkmsswp``): every input is a sum of harmonics of
the record's fundamental :math:`\omega_0 = 2\pi/T`,

.. math::

    u_j(t) = \sum_{k \in K_j} a_k \cos(k\omega_0 t + \phi_k),\qquad K_i \cap K_j = \emptyset,

with **disjoint** harmonic sets :math:`K_j` (by default the band's harmonics dealt out in turn,
input 1 the 1st, (m+1)-th, ... harmonic, input 2 the 2nd, ...). Over whole periods the inputs are
then mutually orthogonal, :math:`\sum_n u_i(t_n) u_j(t_n) = 0`, and each input's Fourier transform
vanishes at the others' harmonics, so one record separates every effector's frequency response
(:mod:`aeframe.signals.mimo`). The phases start from Schroeder's formula for the input's power
spectrum :math:`p_k = a_k^2/\sum a^2` (Schroeder 1970),

.. math::

    \phi_k = -2\pi \sum_{i<k} (k - i)\, p_i ,

and are then optimized for the minimum **relative peak factor**

.. math::

    \mathrm{RPF} = \frac{\max u - \min u}{2\sqrt{2}\,\mathrm{rms}(u)}

(1 for a single sinusoid): iterative clipping (Van der Ouderaa, Schoukens & Renneboog, IEEE
Trans. Instrum. Meas. 37, 1988) followed by minimizing the :math:`L_p` norm of the signal for
growing :math:`p` (Guillaume et al., IEEE Trans. Circuits Syst. 38, 1991), a smooth stand-in for
the peak, with its exact gradient from one FFT (:mod:`aeframe.signals.peak_factor`). Each input
is then shifted in time so that it starts at a zero crossing (Morelli's time shift; the crossing
where the signal is flattest, so the last sample is near zero too) -- a shift changes the phases,
not the harmonics, the power or the RPF of the continuous waveform -- and, with up to 40
harmonics, its sampled peak-to-peak is minimized exactly (SLSQP minimax, the first sample held at
zero); finally it is scaled to its amplitude limit. The phase optimization runs with one BLAS
thread (``threadpoolctl``): scipy's BFGS makes many small matrix products, which a BLAS thread
pool on a loaded machine slows 10-25x.

Frequencies are in rad/s, amplitudes in rad (limits given in deg), times in s.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from ..core.errors import InputError
from ..core.io import atomic_write_text
from .inputs import _check_band, _check_dt, _n_samples, register_design
from .peak_factor import (
    _minimax_polish,
    _optimize_phases,
    _synth,
    relative_peak_factor,
    schroeder_phases,
)


@dataclass
class MultisineDesign:
    """An orthogonal multisine design (plain data; see :func:`orthogonal_multisines`).

    Attributes
    ----------
    time
        Sample times, s, ``(N,)`` (``t = 0`` at the first sample).
    u
        Input samples, rad, ``(N, m)``, one column per input.
    names
        Input (effector) names, ``m`` of them.
    dt, period
        Sample interval and period :math:`T = N_0\\,dt` of one cycle, s.
    periods
        How many periods ``u`` holds.
    harmonics
        Per input, the harmonic numbers :math:`k` (frequency :math:`2\\pi k/T`).
    frequencies
        Per input, the harmonic frequencies, rad/s.
    amplitudes, phases
        Per input, the cosine amplitudes (rad) and phases (rad, at ``t = 0``, after the shift).
    rpf
        Relative peak factor of each input as sampled, ``(m,)``.
    rpf_schroeder
        The RPF of the Schroeder-phased start, ``(m,)`` (what the optimization improved on).
    end_values
        ``max(|u[0]|, |u[-1]|)`` per input, rad: how close each input starts and ends at zero.
    time_shift
        The shift applied to each input, s.
    limits
        Amplitude limit per input, rad (``max|u_j|`` equals it).
    """

    time: np.ndarray
    u: np.ndarray
    names: list[str]
    dt: float
    period: float
    periods: int
    harmonics: list[np.ndarray]
    frequencies: list[np.ndarray]
    amplitudes: list[np.ndarray]
    phases: list[np.ndarray]
    rpf: np.ndarray
    rpf_schroeder: np.ndarray
    end_values: np.ndarray
    time_shift: np.ndarray
    limits: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def n_inputs(self) -> int:
        return len(self.names)

    def write_csv(self, path: str | Path) -> Path:
        """Write the input file for the flight-test team (see :func:`write_input_file`)."""
        return write_input_file(self, path)


def _names_for(inputs: int | Sequence[str]) -> list[str]:
    if isinstance(inputs, bool):
        raise InputError(f"inputs must be a count or names, got {inputs!r}", field="inputs",
                         fix="give the number of effectors or their names")
    if isinstance(inputs, int | np.integer):
        if inputs < 1:
            raise InputError(f"need at least one input, got {inputs}", field="inputs",
                             fix="give the number of effectors or their names")
        return [f"u{j + 1}" for j in range(int(inputs))]
    if isinstance(inputs, str):
        return [inputs]
    names = [str(n) for n in inputs]
    if not names:
        raise InputError("no input names", field="inputs", fix="e.g. ['flap_in', 'flap_out']")
    if len(set(names)) != len(names):
        raise InputError(f"input names repeat: {names}", field="inputs",
                         fix="give every effector its own name")
    return names


def _per_input(spec: Any, names: list[str], what: str) -> np.ndarray:
    """One float per input from a number, a sequence in ``names`` order or ``{name: value}``."""
    if isinstance(spec, Mapping):
        bad = [n for n in spec if n not in names]
        missing = [n for n in names if n not in spec]
        if bad or missing:
            raise InputError(f"{what} names {bad or 'no'} unknown input(s) and leaves out "
                             f"{missing or 'none'}", field=what,
                             fix=f"give one value for each of {names}")
        vals = np.array([float(spec[n]) for n in names])
    else:
        try:
            vals = np.broadcast_to(np.asarray(spec, dtype=float), (len(names),)).copy()
        except (TypeError, ValueError):
            raise InputError(f"{what} must be a number, {len(names)} numbers or a table by "
                             f"input name, got {spec!r}", field=what,
                             fix=f"e.g. {what}=2.0 (deg) for every input") from None
    return vals


def _assign_harmonics(names: list[str], n: int, dt: float, omega_min: float | None,
                      omega_max: float | None, harmonics: Any,
                      noise_every: int | None) -> list[np.ndarray]:
    """Harmonic numbers per input: the user's, checked, or the band's dealt out in turn."""
    m = len(names)
    period = n * dt
    w0 = 2 * np.pi / period
    nyquist = np.pi / dt
    if harmonics is not None:
        if isinstance(harmonics, Mapping):
            missing = [nm for nm in names if nm not in harmonics]
            if missing:
                raise InputError(f"harmonics leave out input(s) {missing}", field="harmonics",
                                 fix=f"give harmonic numbers for each of {names}")
            harmonics = [harmonics[nm] for nm in names]
        sets = [np.atleast_1d(np.asarray(h)) for h in harmonics]
        if len(sets) != m:
            raise InputError(f"harmonics has {len(sets)} sets for {m} inputs", field="harmonics",
                             fix="give one list of harmonic numbers per input")
        out = []
        for j, h in enumerate(sets):
            if h.size == 0 or h.dtype.kind not in "iu" and not np.all(h == np.round(h)):
                raise InputError(f"harmonics of '{names[j]}' must be positive integers k "
                                 f"(frequency 2*pi*k/T), got {h.tolist()}",
                                 field=f"harmonics[{j}]", fix="give whole harmonic numbers")
            k = np.unique(h.astype(int))
            if k.size != h.size:
                raise InputError(f"harmonics of '{names[j]}' repeat a number", field=
                                 f"harmonics[{j}]", fix="list every harmonic once")
            if k[0] < 1 or 2 * k[-1] >= n:
                raise InputError(
                    f"harmonic(s) of '{names[j]}' outside 1..{(n - 1) // 2} (above the Nyquist "
                    f"frequency {nyquist:.4g} rad/s at dt = {dt:g} s, or zero)",
                    field=f"harmonics[{j}]", fix="use harmonics below N/2, or sample faster")
            out.append(k)
        for i in range(m):
            for j in range(i + 1, m):
                common = np.intersect1d(out[i], out[j])
                if common.size:
                    raise InputError(
                        f"inputs '{names[i]}' and '{names[j]}' share harmonic(s) "
                        f"{common.tolist()}: their responses could not be told apart",
                        field="harmonics", fix="give every input its own harmonics (disjoint "
                        "sets), or leave harmonics unset to interleave the band")
        return out
    if omega_min is None or omega_max is None:
        raise InputError("give the band (omega_min, omega_max) or the harmonics",
                         field="omega_min", fix="e.g. omega_min=0.5, omega_max=20 (rad/s)")
    _check_band(omega_min, omega_max)
    if omega_max >= nyquist:
        raise InputError(
            f"omega_max = {omega_max:g} rad/s is at or above the Nyquist frequency "
            f"pi/dt = {nyquist:.4g} rad/s", field="omega_max",
            fix=f"lower omega_max below {nyquist:.4g} rad/s (well below: 0.25/dt = "
                f"{0.25 / dt:.4g} rad/s keeps holds accurate), or sample faster than "
                f"dt = {np.pi / omega_max:.4g} s")
    if omega_min < w0 * (1 - 1e-9):
        raise InputError(
            f"a {period:g} s record's lowest harmonic 2*pi/T = {w0:.4g} rad/s lies above "
            f"omega_min = {omega_min:g} rad/s: the band's low end cannot be excited",
            field="duration", fix=f"lengthen the record to >= 2*pi/omega_min = "
                                  f"{2 * np.pi / omega_min:.4g} s, or raise omega_min to "
                                  f">= {w0:.4g} rad/s")
    k_all = np.arange(int(np.ceil(omega_min / w0 - 1e-9)), int(np.floor(omega_max / w0 + 1e-9)) + 1)
    k_all = k_all[(k_all >= 1) & (2 * k_all < n)]
    if noise_every is not None:
        if int(noise_every) < 2:
            raise InputError(f"noise_every must be >= 2, got {noise_every}", field="noise_every",
                             fix="leave every r-th harmonic free with r >= 2, or None")
        # leave every r-th harmonic to no input: the outputs there are noise only
        k_all = k_all[(np.arange(k_all.size) % int(noise_every)) != int(noise_every) - 1]
    if k_all.size < m:
        raise InputError(
            f"only {k_all.size} harmonic(s) of {w0:.4g} rad/s in [{omega_min:g}, "
            f"{omega_max:g}] rad/s for {m} inputs", field="duration",
            fix="lengthen the record, widen the band or use fewer inputs")
    return [k_all[j::m] for j in range(m)]


def _amplitudes(names: list[str], freqs: list[np.ndarray], power: Any) -> list[np.ndarray]:
    """Relative cosine amplitudes per input from its power spectrum (flat by default)."""
    m = len(names)
    if power is None:
        return [np.ones(w.size) for w in freqs]
    specs = [power[n] for n in names] if isinstance(power, Mapping) else (
        [power] * m if callable(power) else list(power))
    if len(specs) != m:
        raise InputError(f"power has {len(specs)} spectra for {m} inputs", field="power",
                         fix="give one spectrum (a function of omega or one value per harmonic) "
                             "per input")
    out = []
    for j, (spec, w) in enumerate(zip(specs, freqs, strict=True)):
        p = np.asarray(spec(w) if callable(spec) else spec, dtype=float)
        p = np.broadcast_to(p, w.shape) if p.ndim == 0 else p
        if p.shape != w.shape or not np.all(np.isfinite(p)) or np.any(p < 0) or not np.any(p > 0):
            raise InputError(f"power spectrum of '{names[j]}' must give {w.size} finite values "
                             ">= 0, not all zero", field=f"power[{j}]",
                             fix="give relative powers, one per harmonic of that input")
        out.append(np.sqrt(p))
    return out


def _zero_start(n: int, dt: float, k: np.ndarray, amp: np.ndarray, phi: np.ndarray,
                end_tolerance: float) -> tuple[float, np.ndarray]:
    """The time shift that puts one input's first sample on a zero crossing (refined to machine
    precision by Newton steps on the exact cosine sum) with its last sample near zero, and the
    shifted phases; among such crossings the one with the lowest sampled RPF."""
    w = 2 * np.pi * k / (n * dt)
    u = _synth(n, k, np.zeros(k.size, int), amp, phi, 1)[:, 0]
    i = np.flatnonzero(np.sign(u) != np.sign(np.roll(u, -1)))      # crossing in [t_i, t_i+1)
    if i.size == 0:                                                   # pragma: no cover
        return 0.0, phi
    # linear interpolation, then Newton on u(t) = sum a cos(w t + phi)
    u0, u1 = u[i], u[(i + 1) % n]
    tau = (i + np.where(u1 != u0, u0 / (u0 - u1), 0.0)) * dt
    for _ in range(6):
        arg = np.outer(tau, w) + phi
        f = np.cos(arg) @ amp
        df = -(np.sin(arg) * w) @ amp
        tau = tau - np.where(df != 0, f / np.where(df != 0, df, 1.0), 0.0)
    shifted = phi[None, :] + np.outer(tau, w)                          # (C, K)
    X = np.zeros((tau.size, n // 2 + 1), complex)
    X[:, k] = 0.5 * n * amp * np.exp(1j * shifted)
    uc = np.fft.irfft(X, n=n, axis=1)                                  # (C, n)
    peak = np.max(np.abs(uc), axis=1)
    ends = np.maximum(np.abs(uc[:, 0]), np.abs(uc[:, -1])) / peak
    r = (uc.max(axis=1) - uc.min(axis=1)) / (2 * np.sqrt(2) * np.sqrt(np.mean(uc**2, axis=1)))
    ok = ends <= max(end_tolerance, ends.min())
    c = int(np.flatnonzero(ok)[np.argmin(r[ok])])
    return float(tau[c]), np.mod(shifted[c] + np.pi, 2 * np.pi) - np.pi


# the minimax polish is for inputs of at most this many harmonics: with more, the L_p polish at
# p = 512 is within a few 0.1 % of it and SLSQP's cost (~K^3 per step) reaches tens of seconds
MINIMAX_HARMONICS = 40


def _finish_input(n: int, dt: float, k: np.ndarray, amp: np.ndarray,
                  candidates: Sequence[np.ndarray], power_tolerance: float,
                  end_tolerance: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Shift, amplitudes and phases of one input: each candidate shifted to its zero start,
    then (up to :data:`MINIMAX_HARMONICS` harmonics) minimax-polished with the start pinned;
    the lowest sampled RPF wins. With a power tolerance every candidate is polished (moving
    the powers changes which basin is best), else the two best."""
    best: tuple[float, float, np.ndarray, np.ndarray] | None = None
    nz = np.zeros(k.size, int)
    for ph in candidates if power_tolerance > 0 else candidates[:2]:
        shift, phs = _zero_start(n, dt, k, amp, ph, end_tolerance)
        a = amp
        if k.size <= MINIMAX_HARMONICS:
            phs, a = _minimax_polish(n, k, amp, phs, power_tolerance, end_tolerance)
            w = 2 * np.pi * k / n                              # rad per sample
            for _ in range(3):          # SLSQP holds u(0) = 0 to ~1e-10: Newton to rounding
                tau = np.cos(phs) @ a / (np.sin(phs) * w @ a)
                phs = phs + w * tau
        r = float(relative_peak_factor(_synth(n, k, nz, a, phs, 1))[0])
        if best is None or r < best[0]:
            best = (r, shift, np.mod(phs + np.pi, 2 * np.pi) - np.pi, a)
    assert best is not None
    return best[1], best[2], best[3]


def orthogonal_multisines(inputs: int | Sequence[str], duration: float, dt: float,
                          omega_min: float | None = None, omega_max: float | None = None, *,
                          amplitude_deg: Any = 1.0, harmonics: Any = None, power: Any = None,
                          noise_every: int | None = None, periods: int = 1, seed: int | None = 0,
                          restarts: int = 3, iterations: int = 60,
                          end_tolerance: float = 0.05,
                          power_tolerance: float = 0.0) -> MultisineDesign:
    r"""Design orthogonal phase-optimized multisines for ``m`` inputs (Morelli; SIDPAC
    ``mkmsswp``).

    Parameters
    ----------
    inputs
        The number of inputs, or their names (effector names; default ``u1..um``).
    duration
        Length of one period :math:`T`, s (rounded to whole samples: :math:`T = N\,dt`).
    dt
        Sample interval, s.
    omega_min, omega_max
        The band, rad/s: the harmonics :math:`2\pi k/T` inside it are dealt out to the inputs
        in turn (input 1 the lowest, input 2 the next, ...). Not needed with ``harmonics``.
    amplitude_deg
        Amplitude limit per input, deg: one value, one per input or ``{name: deg}``. Each input
        is scaled so that its largest sample equals its limit (returned in rad).
    harmonics
        Harmonic numbers per input instead of the band (one list per input, or
        ``{name: list}``); the sets must be disjoint.
    power
        Relative power spectrum per input (flat by default): one function of ``omega`` for
        every input, or one per input (a function or one value per harmonic).
    noise_every
        Leave every ``noise_every``-th harmonic of the band to no input, so that a single-period
        record still has noise-only frequencies inside the band (see
        :func:`aeframe.signals.mimo.oms_response`).
    periods
        Periods in the returned samples (the design repeated).
    seed
        Seed of the random restarts (Schroeder's phases are always tried first).
    restarts
        Random phase sets tried besides Schroeder's; the lowest RPF per input wins.
    iterations
        Clipping iterations per start (then an :math:`L_p` polish, p = 8...512, and for inputs
        of at most 40 harmonics the minimax polish of the two best starts).
    end_tolerance
        The largest end sample, as a fraction of the peak, accepted when choosing the zero
        crossing to start on (the flattest crossing is used if none meets it).
    power_tolerance
        How far each harmonic's power may move from the requested spectrum, relative (0 to
        1, default 0: exactly the spectrum). With :math:`\epsilon > 0` the final minimax polish
        optimizes the amplitudes with the phases, :math:`a_k^2` within
        :math:`[1-\epsilon, 1+\epsilon]` times the requested, each input's total power kept:
        with interleaved harmonics 3 or 4 inputs x 10 harmonics reach RPF <= 1.1 at
        :math:`\epsilon = 0.2` and not with a flat spectrum (docs/multi_input.md).

    Returns
    -------
    MultisineDesign

    Raises
    ------
    InputError
        A band at or above the Nyquist frequency, a period too short for the band's lowest
        frequency, an amplitude limit that is not positive, harmonics shared by two inputs or
        outside ``1..N/2``, fewer harmonics than inputs.
    """
    dt = _check_dt(dt)
    names = _names_for(inputs)
    m = len(names)
    n = _n_samples(duration, dt, "duration")
    if n < 4:
        raise InputError(f"a period of {n} samples is too short", field="duration",
                         fix="give a period of many samples (duration >> dt)")
    limits_deg = _per_input(amplitude_deg, names, "amplitude_deg")
    bad = [names[j] for j in range(m) if not (np.isfinite(limits_deg[j]) and limits_deg[j] > 0)]
    if bad:
        raise InputError(f"amplitude limit of input(s) {bad} is not > 0 deg: nothing would be "
                         "excited", field="amplitude_deg",
                         fix="give each effector a positive amplitude limit in deg (e.g. 2)")
    for what, v, least in (("periods", periods, 1), ("restarts", restarts, 0),
                           ("iterations", iterations, 0)):
        # a whole number, also as a float (2.0) or numpy scalar; not 1.5, not True
        if isinstance(v, bool | np.bool_) or np.ndim(v) != 0 or np.asarray(v).dtype.kind \
                not in "iuf" or not np.isfinite(v) or v != int(v) or v < least:
            raise InputError(f"{what} must be a whole number >= {least}, got {v!r}", field=what,
                             fix=f"give a whole number of {what} (e.g. {what}={max(least, 1)})")
    tol = float(power_tolerance)
    if not 0 <= tol < 1:
        raise InputError(f"power_tolerance must be in [0, 1), got {power_tolerance!r}",
                         field="power_tolerance",
                         fix="give the relative power change allowed per harmonic, e.g. 0.2, "
                             "or 0 for the exact spectrum")
    ks = _assign_harmonics(names, n, dt, omega_min, omega_max, harmonics, noise_every)
    period = n * dt
    freqs = [2 * np.pi * k / period for k in ks]
    rel = _amplitudes(names, freqs, power)
    # drop zero-power harmonics: they belong to no input (noise-only frequencies)
    ks = [k[a > 0] for k, a in zip(ks, rel, strict=True)]
    freqs = [w[a > 0] for w, a in zip(freqs, rel, strict=True)]
    rel = [a[a > 0] for a in rel]
    rows = np.concatenate(ks)
    cols = np.concatenate([np.full(k.size, j) for j, k in enumerate(ks)])
    amp = np.concatenate(rel)
    phi0 = np.concatenate([schroeder_phases(a**2) for a in rel])
    rpf0 = relative_peak_factor(_synth(n, rows, cols, amp, phi0, m))
    rng = np.random.default_rng(seed)
    starts = [phi0] + [rng.uniform(-np.pi, np.pi, phi0.size) for _ in range(int(restarts))]
    with threadpool_limits(limits=1, user_api="blas"):     # see _optimize_phases: 10-25x
        found = _optimize_phases(n, rows, cols, amp, m, starts, int(iterations))
        # per input: shift to a zero start, polish the peak-to-peak there, scale to the limit
        shifts, phases, amps = np.zeros(m), [], []
        for j in range(m):
            sel = cols == j
            shifts[j], ph, a = _finish_input(n, dt, ks[j], amp[sel], found[j], tol,
                                             end_tolerance)
            phases.append(ph)
            amps.append(a)
    amp = np.concatenate(amps)
    limits = np.deg2rad(limits_deg)
    u1 = _synth(n, rows, cols, amp, np.concatenate(phases), m)
    gain = limits / np.max(np.abs(u1), axis=0)
    amps = [a * g for a, g in zip(amps, gain, strict=True)]
    u1 = u1 * gain
    u = np.tile(u1, (int(periods), 1))
    rpf = relative_peak_factor(u1)
    ends = np.maximum(np.abs(u1[0]), np.abs(u1[-1]))
    return MultisineDesign(
        time=np.arange(u.shape[0]) * dt, u=u, names=names, dt=dt, period=period,
        periods=int(periods), harmonics=ks, frequencies=freqs, amplitudes=amps, phases=phases,
        rpf=rpf, rpf_schroeder=rpf0, end_values=ends, time_shift=shifts, limits=limits,
        metadata={"method": "orthogonal phase-optimized multisines (Morelli)", "seed": seed,
                  "band": None if harmonics is not None else (omega_min, omega_max),
                  "noise_every": noise_every, "power_tolerance": tol})


def write_input_file(design: MultisineDesign, path: str | Path) -> Path:
    """Write a design as the flight-test team's input file, atomically.

    CSV: a header ``time,<name 1>,...,<name m>``, then one row per sample: time in s, each
    effector's command in rad (full precision). Written through
    :func:`aeframe.core.io.atomic_write_text`: the file is complete or absent.

    Returns
    -------
    pathlib.Path
    """
    if not isinstance(design, MultisineDesign):
        raise InputError(f"write_input_file takes a MultisineDesign, got {type(design).__name__}",
                         field="design", fix="pass the result of orthogonal_multisines(...) (its "
                                             "names, time and samples are written)")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["time", *design.names])
    for t, row in zip(design.time, design.u, strict=True):
        w.writerow([repr(float(t)), *(repr(float(v)) for v in row)])
    return atomic_write_text(path, buf.getvalue())


def oms_maneuver(dt: float, omega_min: float, omega_max: float, duration: float,
                 amplitude: Any = 1.0, inputs: Any = 1, **options: Any
                 ) -> tuple[np.ndarray, dict[str, Any]]:
    """Orthogonal multisines as a maneuver: :func:`~aeframe.signals.inputs.design_input`'s kind
    ``"oms"`` (and so ``simulated-time``'s ``input = {kind = "oms", ...}``).

    ``amplitude`` is in rad, as for every maneuver (one value or one per input); ``inputs`` the
    number or names of the inputs; ``options`` go to :func:`orthogonal_multisines`
    (``harmonics``, ``power``, ``periods``, ``seed``, ``restarts``, ...).

    Returns
    -------
    (samples, extra)
        ``(N,)`` samples for one input, ``(N, m)`` for several; ``extra`` for the part record:
        ``period`` (samples), ``names``, ``frequencies`` (every input's, sorted),
        ``frequencies_by_input`` and ``rpf``.
    """
    d = orthogonal_multisines(inputs, duration, dt, omega_min, omega_max,
                              amplitude_deg=np.rad2deg(np.asarray(amplitude, dtype=float)),
                              **options)
    extra = {"period": int(round(d.period / dt)), "names": list(d.names),
             "frequencies": np.sort(np.concatenate(d.frequencies)).tolist(),
             "frequencies_by_input": [w.tolist() for w in d.frequencies], "rpf": d.rpf.tolist()}
    return (d.u[:, 0] if d.n_inputs == 1 else d.u), extra


register_design("oms", oms_maneuver, band=True)


__all__ = [
    "MultisineDesign",
    "oms_maneuver",
    "orthogonal_multisines",
    "relative_peak_factor",
    "schroeder_phases",
    "write_input_file",
]
