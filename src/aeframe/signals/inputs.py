r"""Flight-test input design, exact sampled-data simulation, turbulence and sensor noise.

Conventions
-----------
Samples are taken at :math:`t_n = n\,\Delta t`, :math:`n = 0..N-1`. Inputs are *zero-order
held*: :math:`u(t) = u_n` on :math:`[t_n, t_{n+1})`, as a flight-control computer or a test
box commands them. With that hold the continuous system
:math:`\dot x = A x + B u` is discretized exactly,

.. math::

    \exp\left(\begin{bmatrix} A & B \\ 0 & 0 \end{bmatrix}\Delta t\right)
    = \begin{bmatrix} \Phi & \Gamma \\ 0 & I \end{bmatrix},\qquad
    x_{n+1} = \Phi x_n + \Gamma u_n,\qquad y_n = C x_n + D u_n,

so the simulated samples equal the continuous solution at the sample instants (no integration
error). Vertical turbulence (Dryden) is an extra, exactly discretized shaping filter whose output
:math:`w_g` enters the aerodynamics as an angle-of-attack increment :math:`w_g/u` (the ``alpha``
column of ``A``; the ``alpha`` sensor, a vane, and the ``a_z`` output see it through the ``alpha``
column of ``C``). Every random draw comes from one seeded ``numpy.random.Generator``.

All frequencies are in rad/s, times in s.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ..core.errors import InputError


def _real_scalar(x: Any) -> bool:
    """A real number: a Python or numpy scalar or a 0-d numeric array (not a bool, a string)."""
    return (not isinstance(x, bool | np.bool_) and np.ndim(x) == 0
            and np.asarray(x).dtype.kind in "iuf")


def _n_samples(duration: float, dt: float, what: str) -> int:
    if not _real_scalar(duration) or not (np.isfinite(duration) and duration > 0):
        raise InputError(f"{what} must be a number of seconds > 0, got {duration!r}", field=what,
                         fix="give a positive duration in seconds")
    return int(round(duration / dt))


def _check_dt(dt: float) -> float:
    if not _real_scalar(dt):
        raise InputError(f"sample interval must be a number of seconds, got {dt!r}", field="dt",
                         fix="give a positive sample interval (e.g. dt=0.01)")
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0):
        raise InputError(f"sample interval must be > 0 s, got {dt!r}", field="dt",
                         fix="give a positive sample interval (e.g. sample_rate=100 Hz)")
    return dt


def doublet(dt: float, amplitude: float = 1.0, pulse_width: float = 1.0) -> np.ndarray:
    """Doublet: ``+amplitude`` for ``pulse_width`` s, then ``-amplitude`` for ``pulse_width`` s.

    Parameters
    ----------
    dt
        Sample interval, s.
    amplitude
        Pulse height (input units, e.g. rad).
    pulse_width
        Duration of each half, s. Its spectrum peaks near :math:`2.33/\\tau` rad/s.

    Returns
    -------
    numpy.ndarray
        Samples of the ``2 * pulse_width`` s maneuver.
    """
    dt = _check_dt(dt)
    m = _n_samples(pulse_width, dt, "pulse_width")
    return amplitude * np.r_[np.ones(m), -np.ones(m)]


def three_two_one_one(dt: float, amplitude: float = 1.0, unit_time: float = 0.5) -> np.ndarray:
    """The 3-2-1-1 multistep: pulses of 3, 2, 1 and 1 ``unit_time`` with alternating sign.

    Returns the ``7 * unit_time`` s maneuver sampled at ``dt``.
    """
    dt = _check_dt(dt)
    m = _n_samples(unit_time, dt, "unit_time")
    return amplitude * np.r_[np.ones(3 * m), -np.ones(2 * m), np.ones(m), -np.ones(m)]


def linear_sweep(dt: float, omega_min: float, omega_max: float, duration: float,
                 amplitude: float = 1.0) -> np.ndarray:
    r"""Linear frequency sweep :math:`A\sin\phi(t)`, instantaneous frequency from ``omega_min`` to
    ``omega_max`` rad/s linearly in time."""
    dt = _check_dt(dt)
    _check_band(omega_min, omega_max)
    t = np.arange(_n_samples(duration, dt, "duration")) * dt
    phase = omega_min * t + 0.5 * (omega_max - omega_min) * t**2 / duration
    return amplitude * np.sin(phase)


def log_sweep(dt: float, omega_min: float, omega_max: float, duration: float,
              amplitude: float = 1.0) -> np.ndarray:
    r"""Logarithmic (exponential) sweep: instantaneous frequency
    :math:`\omega(t) = \omega_{min}(\omega_{max}/\omega_{min})^{t/T}`."""
    dt = _check_dt(dt)
    _check_band(omega_min, omega_max)
    t = np.arange(_n_samples(duration, dt, "duration")) * dt
    r = np.log(omega_max / omega_min)
    phase = omega_min * duration / r * np.expm1(r * t / duration)
    return amplitude * np.sin(phase)


def _check_band(omega_min: float, omega_max: float) -> None:
    if not (np.isfinite(omega_min) and np.isfinite(omega_max) and 0 < omega_min < omega_max):
        raise InputError(f"need 0 < omega_min < omega_max (rad/s), got {omega_min}, {omega_max}",
                         field="omega_min", fix="e.g. omega_min=0.5, omega_max=30")


def multisine_frequencies(omega_min: float, omega_max: float, duration: float) -> np.ndarray:
    """Harmonics of the fundamental ``2 pi / duration`` inside ``[omega_min, omega_max]``."""
    _check_band(omega_min, omega_max)
    w0 = 2 * np.pi / duration
    k = np.arange(max(1, int(np.ceil(omega_min / w0 - 1e-9))), int(np.floor(omega_max / w0 + 1e-9)) + 1)
    if k.size == 0:
        raise InputError(f"no harmonic of 2*pi/{duration:g} s = {w0:.4g} rad/s lies in "
                         f"[{omega_min:g}, {omega_max:g}] rad/s", field="duration",
                         fix="lengthen the multisine or widen its band")
    return k * w0


def multisine(dt: float, omega_min: float, omega_max: float, duration: float,
              amplitude: float = 1.0, normalize: str = "peak") -> np.ndarray:
    r"""Schroeder-phased multisine: equal-power harmonics of :math:`2\pi/T` in the band.

    .. math::

        u(t) = \sum_{k=1}^{K} \cos(\omega_k t + \phi_k),\qquad
        \phi_k = -\pi k (k - 1) / K

    (Schroeder, IEEE Trans. Inf. Theory 16, 1970), which keeps the peak factor low. The signal is
    periodic in ``duration``; sampled at ``dt`` it holds ``round(duration/dt)`` samples of one
    period, so the harmonics fall exactly on the record's discrete-Fourier-transform bins.

    Parameters
    ----------
    normalize
        ``"peak"``: scale so that ``max|u| = amplitude``; ``"rms"``: so that the RMS equals
        ``amplitude``.
    """
    dt = _check_dt(dt)
    n = _n_samples(duration, dt, "duration")
    period = n * dt
    w = multisine_frequencies(omega_min, omega_max, period)
    K = w.size
    k = np.arange(1, K + 1)
    phi = -np.pi * k * (k - 1) / K
    t = np.arange(n) * dt
    u = np.cos(np.outer(t, w) + phi).sum(axis=1)
    if normalize == "peak":
        u *= amplitude / np.max(np.abs(u))
    elif normalize == "rms":
        u *= amplitude / np.sqrt(np.mean(u**2))
    else:
        raise InputError(f"unknown normalize {normalize!r}", field="normalize",
                         fix="use 'peak' or 'rms'")
    return u


_DESIGNS: dict[str, Callable[..., np.ndarray]] = {
    "doublet": doublet,
    "3211": three_two_one_one,
    "3-2-1-1": three_two_one_one,
    "sweep": linear_sweep,
    "linear_sweep": linear_sweep,
    "logsweep": log_sweep,
    "log_sweep": log_sweep,
    "multisine": multisine,
}
#: kinds that take a band: design_input gives them omega_min, omega_max and duration defaults
_BAND_KINDS = {"sweep", "linear_sweep", "logsweep", "log_sweep", "multisine"}


def register_design(name: str, design: Callable[..., Any], *, band: bool = False) -> None:
    """Add a maneuver kind to :func:`design_input` (and so to ``simulated-time``'s ``input``).

    Parameters
    ----------
    name
        The ``kind`` that selects it.
    design
        ``design(dt, **parameters)`` returning the samples, ``(N,)`` or ``(N, m)`` for a
        multi-input maneuver, or ``(samples, extra)`` with ``extra`` a dict merged into the
        maneuver's part record.
    band
        Whether it takes a band (``omega_min``, ``omega_max``, ``duration`` defaults 1, 20 rad/s
        and 20 s, as the sweeps and the multisine).
    """
    _DESIGNS[str(name)] = design
    if band:
        _BAND_KINDS.add(str(name))



def design_input(spec: str | Mapping[str, Any] | Sequence[Any], dt: float) -> tuple[np.ndarray, list]:
    """Samples of an input described by a spec, and the parts it is made of.

    Parameters
    ----------
    spec
        A design name (``"doublet"``, ``"3211"``, ``"sweep"``, ``"logsweep"``, ``"multisine"``,
        default parameters), a dict ``{"kind": name, **parameters, "delay": s, "rest": s}``
        (``delay``/``rest``: zeros before/after the maneuver), or a list of those, played one
        after the other.
    dt
        Sample interval, s.

    Returns
    -------
    u : numpy.ndarray
        Input samples, ``(N,)`` (or ``(N, m)`` for a multi-input design).
    parts : list of dict
        One record per segment: ``kind``, ``start``/``stop`` sample indices of the maneuver, and
        for a multisine its ``period`` samples and ``frequencies``; an ``"oms"`` part also has
        ``names``, ``frequencies_by_input`` and ``rpf`` (its ``frequencies`` are all inputs').
    """
    dt = _check_dt(dt)
    specs = [spec] if isinstance(spec, str | Mapping) else list(spec)
    if not specs:
        raise InputError("empty input sequence", field="input", fix="give at least one maneuver")
    pieces: list[np.ndarray] = []
    parts: list[dict[str, Any]] = []
    pos = 0
    for i, s in enumerate(specs):
        s = {"kind": s} if isinstance(s, str) else dict(s)
        kind = str(s.pop("kind", ""))
        if kind not in _DESIGNS:
            raise InputError(f"unknown input design {kind!r}", field=f"input[{i}].kind",
                             fix=f"use one of {sorted(set(_DESIGNS))}")
        delay = float(s.pop("delay", 0.0))
        rest = float(s.pop("rest", 0.0))
        if delay < 0 or rest < 0:
            raise InputError("delay and rest must be >= 0 s", field=f"input[{i}]",
                             fix="give non-negative padding")
        s.setdefault("amplitude", 1.0)
        if kind in _BAND_KINDS:
            s.setdefault("omega_min", 1.0)
            s.setdefault("omega_max", 20.0)
            s.setdefault("duration", 20.0)
        try:
            out = _DESIGNS[kind](dt, **s)
        except TypeError as exc:
            raise InputError(f"bad parameters for input design {kind!r}: {exc}",
                             field=f"input[{i}]", fix=f"see aeframe.signals.{_DESIGNS[kind].__name__}"
                             ) from None
        extra: dict[str, Any] = {}
        if isinstance(out, tuple):
            out, extra = out
        u = np.asarray(out, dtype=float)
        nd = int(round(delay / dt))
        width = u.shape[1:]
        if pieces and pieces[-1].shape[1:] != width:
            raise InputError(f"maneuver {i} drives {width[0] if width else 1} input(s), the one "
                             f"before it {pieces[-1].shape[1] if pieces[-1].ndim > 1 else 1}",
                             field=f"input[{i}]", fix="give every maneuver of a sequence the "
                             "same number of inputs")
        rec: dict[str, Any] = {"kind": kind, "start": pos + nd, "stop": pos + nd + u.shape[0]}
        if kind == "multisine":
            rec["period"] = u.size
            rec["frequencies"] = multisine_frequencies(s["omega_min"], s["omega_max"],
                                                       u.size * dt).tolist()
        rec.update(extra)
        parts.append(rec)
        pieces += [np.zeros((nd, *width)), u, np.zeros((int(round(rest / dt)), *width))]
        pos += pieces[-3].shape[0] + u.shape[0] + pieces[-1].shape[0]
    return np.concatenate(pieces), parts


def excited_band(u: np.ndarray, dt: float, fraction: float = 0.1) -> tuple[float, float]:
    """Frequency range (rad/s) over which the input's spectrum magnitude is at least ``fraction``
    of its peak (an estimate of the band the maneuver excites; used for default analysis bands)."""
    u = np.asarray(u, dtype=float)
    u = u - u.mean()
    n = 8 * u.size                                          # zero padding: a smooth magnitude
    U = np.abs(np.fft.rfft(u, n))
    w = 2 * np.pi * np.fft.rfftfreq(n, dt)
    if not np.any(U > 0):
        raise InputError("the input is constant: nothing is excited", field="input",
                         fix="give a maneuver")
    idx = np.flatnonzero(U[1:] >= fraction * U[1:].max()) + 1
    return float(w[idx[0]]), float(w[idx[-1]])


__all__ = [
    "doublet",
    "three_two_one_one",
    "linear_sweep",
    "log_sweep",
    "multisine_frequencies",
    "multisine",
    "design_input",
    "register_design",
    "excited_band",
]
