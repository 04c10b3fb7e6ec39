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

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import scipy.linalg

from .errors import InputError

# ---------------------------------------------------------------------------------------------
# input designs
# ---------------------------------------------------------------------------------------------


def _n_samples(duration: float, dt: float, what: str) -> int:
    if not (np.isfinite(duration) and duration > 0):
        raise InputError(f"{what} must be > 0 s, got {duration!r}", field=what,
                         fix="give a positive duration in seconds")
    return int(round(duration / dt))


def _check_dt(dt: float) -> float:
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


_DESIGNS = {
    "doublet": doublet,
    "3211": three_two_one_one,
    "3-2-1-1": three_two_one_one,
    "sweep": linear_sweep,
    "linear_sweep": linear_sweep,
    "logsweep": log_sweep,
    "log_sweep": log_sweep,
    "multisine": multisine,
}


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
        Input samples.
    parts : list of dict
        One record per segment: ``kind``, ``start``/``stop`` sample indices of the maneuver, and
        for a multisine its ``period`` samples and ``frequencies``.
    """
    dt = _check_dt(dt)
    specs = [spec] if isinstance(spec, str | Mapping) else list(spec)
    if not specs:
        raise InputError("empty input sequence", field="input", fix="give at least one maneuver")
    pieces, parts, pos = [], [], 0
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
        if kind in ("sweep", "linear_sweep", "logsweep", "log_sweep", "multisine"):
            s.setdefault("omega_min", 1.0)
            s.setdefault("omega_max", 20.0)
            s.setdefault("duration", 20.0)
        try:
            u = _DESIGNS[kind](dt, **s)
        except TypeError as exc:
            raise InputError(f"bad parameters for input design {kind!r}: {exc}",
                             field=f"input[{i}]", fix=f"see aeframe.signals.{_DESIGNS[kind].__name__}"
                             ) from None
        nd = int(round(delay / dt))
        rec: dict[str, Any] = {"kind": kind, "start": pos + nd, "stop": pos + nd + u.size}
        if kind == "multisine":
            rec["period"] = u.size
            rec["frequencies"] = multisine_frequencies(s["omega_min"], s["omega_max"],
                                                       u.size * dt).tolist()
        parts.append(rec)
        pieces += [np.zeros(nd), u, np.zeros(int(round(rest / dt)))]
        pos += pieces[-3].size + u.size + pieces[-1].size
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


# ---------------------------------------------------------------------------------------------
# exact discretization and simulation
# ---------------------------------------------------------------------------------------------


def zoh_discretize(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Exact zero-order-hold discretization by the matrix exponential of the augmented matrix.

    .. math::

        \exp\left(\begin{bmatrix} A & B \\ 0 & 0 \end{bmatrix}\Delta t\right)
        = \begin{bmatrix} \Phi & \Gamma \\ 0 & I \end{bmatrix}

    ``A`` ``(..., n, n)`` and ``B`` ``(..., n, m)`` may carry leading batch axes (one
    ``scipy.linalg.expm`` call on the stack). Returns ``(Phi, Gamma)``.
    """
    dt = _check_dt(dt)
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = A.shape[-1], B.shape[-1]
    M = np.zeros(A.shape[:-2] + (n + m, n + m))
    M[..., :n, :n] = A * dt
    M[..., :n, n:] = B * dt
    E = scipy.linalg.expm(M)
    return E[..., :n, :n], E[..., :n, n:]


def van_loan(A: np.ndarray, G: np.ndarray, intensity: np.ndarray | float, dt: float
             ) -> tuple[np.ndarray, np.ndarray]:
    r"""Exact discretization of :math:`\dot x = A x + G w` with white noise of intensity ``Q``
    (:math:`E\,w(t)w(s)^T = Q\,\delta(t-s)`): returns :math:`\Phi = e^{A\Delta t}` and
    :math:`Q_d = \int_0^{\Delta t} e^{A\tau} G Q G^T e^{A^T\tau}\,d\tau` (Van Loan, 1978)."""
    A = np.asarray(A, dtype=float)
    G = np.atleast_2d(np.asarray(G, dtype=float))
    Q = np.atleast_2d(np.asarray(intensity, dtype=float))
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = G @ Q @ G.T
    M[n:, n:] = A.T
    E = scipy.linalg.expm(M * dt)
    Phi = E[n:, n:].T
    Qd = Phi @ E[:n, n:]
    return Phi, 0.5 * (Qd + Qd.T)


def simulate(Phi: np.ndarray, Gamma: np.ndarray, C: np.ndarray, D: np.ndarray, u: np.ndarray,
             x0: np.ndarray | None = None, w: np.ndarray | None = None,
             Gamma_next: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Run ``x[n+1] = Phi x[n] + Gamma u[n] + Gamma_next u[n+1] + w[n]``, ``y[n] = C x[n] + D u[n]``.

    Parameters
    ----------
    u
        Inputs ``(N,)`` or ``(N, m)``.
    x0
        Initial state (default zero: trimmed flight).
    w
        Optional discrete process disturbance ``(N, n)``.
    Gamma_next
        Input matrix of the next sample (mid-interval hold, see :func:`hold_matrices`); the
        input after the last sample is taken equal to it.

    Returns
    -------
    x : numpy.ndarray
        States ``(N, n)`` at the sample instants.
    y : numpy.ndarray
        Outputs ``(N, p)``.
    """
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    N, n = u.shape[0], Phi.shape[0]
    drive = u @ Gamma.T
    if Gamma_next is not None:
        drive += np.vstack([u[1:], u[-1:]]) @ Gamma_next.T
    if w is not None:
        drive = drive + w
    x = np.empty((N, n))
    xk = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).copy()
    for k in range(N):             # N small mat-vecs; the recursion is inherently sequential
        x[k] = xk
        xk = Phi @ xk + drive[k]
    return x, x @ C.T + u @ D.T


HOLDS = ("zoh-mid", "zoh")


def hold_matrices(A: np.ndarray, B: np.ndarray, dt: float, hold: str = "zoh-mid"
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    r"""Exact sampled-data matrices for a held input: ``(Phi, Gamma, Gamma_next)``.

    ``"zoh"``: the command changes *at* the sample instants (``u_n`` on
    :math:`[t_n, t_{n+1})`): :math:`x_{n+1} = \Phi x_n + \Gamma u_n`, ``Gamma_next = None``.

    ``"zoh-mid"`` (aeframe's default): the command changes halfway *between* samples
    (``u_n`` on :math:`[t_n - \Delta t/2, t_n + \Delta t/2)`), so no output is sampled at a
    jump of the feed-through term ``D u``: with the half-step :math:`\Phi_h, \Gamma_h`,
    :math:`x_{n+1} = \Phi_h^2 x_n + \Phi_h\Gamma_h u_n + \Gamma_h u_{n+1}`. For
    measured, smooth inputs this is also the better (midpoint) approximation.
    """
    if hold == "zoh":
        Phi, Gam = zoh_discretize(A, B, dt)
        return Phi, Gam, None
    if hold != "zoh-mid":
        raise InputError(f"unknown hold {hold!r}", field="hold", fix=f"use one of {HOLDS}")
    Ph, Gh = zoh_discretize(A, B, 0.5 * dt)
    return Ph @ Ph, Ph @ Gh, Gh


def periodic_initial_state(Phi: np.ndarray, Gamma: np.ndarray, u_period: np.ndarray,
                           Gamma_next: np.ndarray | None = None) -> np.ndarray:
    r"""Initial state of the periodic steady state for an input repeated with period ``len(u)``:
    :math:`x_0 = (I - \Phi^N)^{-1} x_N|_{x_0 = 0}` (every transient gone)."""
    u = np.asarray(u_period, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    n = Phi.shape[0]
    drive = u @ Gamma.T
    if Gamma_next is not None:
        drive += np.roll(u, -1, axis=0) @ Gamma_next.T        # the input wraps around
    xk = np.zeros(n)
    for d in drive:
        xk = Phi @ xk + d
    PhiN = np.linalg.matrix_power(Phi, u.shape[0])
    return np.linalg.solve(np.eye(n) - PhiN, xk)


# ---------------------------------------------------------------------------------------------
# Dryden vertical turbulence
# ---------------------------------------------------------------------------------------------


def dryden_psd(omega: np.ndarray, sigma: float, length: float, airspeed: float) -> np.ndarray:
    r"""One-sided Dryden vertical-gust PSD in (m/s)^2 per rad/s (MIL-F-8785C form):

    .. math::

        \Phi_w(\omega) = \sigma_w^2\,\frac{L_w}{\pi V}\,
        \frac{1 + 3 (L_w\omega/V)^2}{\left(1 + (L_w\omega/V)^2\right)^2},\qquad
        \int_0^\infty \Phi_w\,d\omega = \sigma_w^2.
    """
    a = length / airspeed
    x2 = (a * np.asarray(omega, dtype=float)) ** 2
    return sigma**2 * a / np.pi * (1 + 3 * x2) / (1 + x2) ** 2


def dryden_filter(sigma: float, length: float, airspeed: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    r"""State-space shaping filter of :func:`dryden_psd`.

    :math:`H(s) = \sigma\sqrt{L/(\pi V)}\,(1 + \sqrt3\,a s)/(1 + a s)^2`, :math:`a = L/V`,
    driven by white noise of intensity :math:`\pi` (so that the one-sided output PSD is
    :math:`|H(j\omega)|^2`). Returns ``(A, B, C, intensity)``.
    """
    for name, v in (("sigma", sigma), ("length", length), ("airspeed", airspeed)):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"Dryden {name} must be > 0, got {v!r}", field=f"turbulence.{name}",
                             fix="give sigma in m/s, length in m (e.g. 533 m above 2000 ft)")
    a = length / airspeed
    K = sigma * np.sqrt(length / (np.pi * airspeed))
    A = np.array([[0.0, 1.0], [-1.0 / a**2, -2.0 / a]])
    B = np.array([[0.0], [1.0]])
    C = (K / a**2) * np.array([[1.0, np.sqrt(3.0) * a]])
    return A, B, C, np.pi


def dryden_vertical(n: int, dt: float, sigma: float, length: float, airspeed: float,
                    rng: np.random.Generator) -> np.ndarray:
    """``n`` samples of Dryden vertical gust velocity (m/s), exactly discretized (Van Loan), starting
    from the filter's stationary distribution."""
    A, B, C, q = dryden_filter(sigma, length, airspeed)
    Phi, Qd = van_loan(A, B, q, dt)
    P = scipy.linalg.solve_continuous_lyapunov(A, -q * B @ B.T)     # stationary covariance
    x = _mvn(rng, P, 1)[0]
    Lq = _sqrtm_psd(Qd)
    noise = rng.standard_normal((n, 2)) @ Lq.T
    out = np.empty(n)
    for k in range(n):
        out[k] = C[0] @ x
        x = Phi @ x + noise[k]
    return out


def _sqrtm_psd(S: np.ndarray) -> np.ndarray:
    """A square root ``L`` with ``L L^T = S`` for a symmetric positive semi-definite ``S``."""
    vals, vecs = np.linalg.eigh(0.5 * (S + S.T))
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


def _mvn(rng: np.random.Generator, S: np.ndarray, n: int) -> np.ndarray:
    return rng.standard_normal((n, S.shape[0])) @ _sqrtm_psd(S).T


# ---------------------------------------------------------------------------------------------
# flight-test simulation of a linear model
# ---------------------------------------------------------------------------------------------


def simulate_flight(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, u: np.ndarray,
                    dt: float, *, hold: str = "zoh-mid", airspeed: float | None = None,
                    turbulence: Mapping[str, float] | None = None,
                    rng: np.random.Generator | None = None, x0: np.ndarray | str | None = None,
                    alpha_index: int = 0) -> dict[str, np.ndarray]:
    """Outputs (and states) of a continuous LTI model under a held input, optionally with Dryden
    vertical turbulence as a process disturbance.

    The gust's shaping filter is appended to the aircraft's states and the joint system is
    discretized exactly (the input by its hold, see :func:`hold_matrices`; the white driving
    noise by Van Loan's method), so the turbulence response is exact in distribution at the
    samples.

    Parameters
    ----------
    hold
        ``"zoh-mid"`` (default) or ``"zoh"``; see :func:`hold_matrices`.
    turbulence
        ``{"sigma": m/s, "length": m}`` (Dryden vertical scale, e.g. 533 m at altitude).
    airspeed
        True airspeed, m/s (needed with turbulence: the gust enters as ``w_g / u``).
    x0
        Initial aircraft state; ``None`` (trim, zero) or ``"periodic"``: the periodic steady state
        of the input repeated (every transient gone; for periodic inputs such as a multisine).
    alpha_index
        Index of the angle-of-attack state (and the column of ``A``/``C`` the gust enters by).

    Returns
    -------
    dict
        ``x`` (N, n) states, ``y`` (N, p) outputs, ``w_g`` (N,) gust velocity (zeros without
        turbulence).
    """
    dt = _check_dt(dt)
    A, B, C, D = (np.asarray(m, dtype=float) for m in (A, B, C, D))
    u = np.asarray(u, dtype=float)
    u2 = u[:, None] if u.ndim == 1 else u
    N, n = u2.shape[0], A.shape[0]
    if isinstance(x0, str):
        if x0 != "periodic":
            raise InputError(f"unknown initial state {x0!r}", field="initial_state",
                             fix="use None (trim) or 'periodic'")
        Phi0, Gam0, Gn0 = hold_matrices(A, B, dt, hold)
        x0 = periodic_initial_state(Phi0, Gam0, u2, Gn0)
    if not turbulence:
        Phi, Gam, Gn = hold_matrices(A, B, dt, hold)
        x, y = simulate(Phi, Gam, C, D, u2, x0, Gamma_next=Gn)
        return {"x": x, "y": y, "w_g": np.zeros(N)}
    if airspeed is None or rng is None:
        raise InputError("turbulence needs the airspeed and a random generator", field="turbulence",
                         fix="pass airspeed= and rng=")
    extra = set(turbulence) - {"sigma", "length"}
    if extra:
        raise InputError(f"unknown turbulence keys {sorted(extra)}", field="turbulence",
                         fix="give {'sigma': m/s, 'length': m}")
    Ag, Bg, Cg, q = dryden_filter(float(turbulence.get("sigma", 1.0)),
                                  float(turbulence.get("length", 533.0)), float(airspeed))
    e_alpha = A[:, alpha_index] / airspeed         # d(xdot)/d(w_g): the aerodynamic alpha column
    Aa = np.zeros((n + 2, n + 2))
    Aa[:n, :n] = A
    Aa[:n, n:] = np.outer(e_alpha, Cg[0])
    Aa[n:, n:] = Ag
    Ba = np.vstack([B, np.zeros((2, B.shape[1]))])
    Ga = np.vstack([np.zeros((n, 1)), Bg])
    Phi, Gam, Gn = hold_matrices(Aa, Ba, dt, hold)
    _, Qd = van_loan(Aa, Ga, q, dt)
    xa0 = np.zeros(n + 2)
    if x0 is not None:
        xa0[:n] = x0
    Pg = scipy.linalg.solve_continuous_lyapunov(Ag, -q * Bg @ Bg.T)
    xa0[n:] = _mvn(rng, Pg, 1)[0]
    w = rng.standard_normal((N, n + 2)) @ _sqrtm_psd(Qd).T
    Ca = np.hstack([C, np.outer(C[:, alpha_index] / airspeed, Cg[0])])
    xa, y = simulate(Phi, Gam, Ca, D, u2, xa0, w, Gamma_next=Gn)
    return {"x": xa[:, :n], "y": y, "w_g": xa[:, n:] @ Cg[0]}


def sensor_noise(y: np.ndarray, rng: np.random.Generator, names: Sequence[str],
                 std: float | Mapping[str, float] | None = None,
                 snr: float | Mapping[str, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Add white Gaussian sensor noise per channel.

    Parameters
    ----------
    y
        Clean outputs ``(N, p)``.
    names
        Channel names (keys of ``std``/``snr`` mappings).
    std
        Noise standard deviation: one value for all channels or ``{channel: std}`` (channel units).
    snr
        Amplitude signal-to-noise ratio, ``RMS(y_j - mean y_j) / std_j``: one value or per channel.
        Used for channels ``std`` does not set.

    Returns
    -------
    (noisy outputs, per-channel std used)
    """
    names = list(names)
    sig = np.zeros(len(names))

    def per_channel(spec, what):
        if spec is None:
            return {}
        if isinstance(spec, Mapping):
            bad = [k for k in spec if k not in names]
            if bad:
                raise InputError(f"{what} names unknown channel(s) {bad}", field=what,
                                 fix=f"use channel names {names}")
            return {k: float(v) for k, v in spec.items()}
        return {k: float(spec) for k in names}

    s_std, s_snr = per_channel(std, "noise_std"), per_channel(snr, "noise_snr")
    for j, nm in enumerate(names):
        if nm in s_std:
            sig[j] = s_std[nm]
        elif nm in s_snr:
            if not s_snr[nm] > 0:
                raise InputError(f"SNR must be > 0, got {s_snr[nm]}", field=f"noise_snr.{nm}",
                                 fix="give a positive amplitude ratio")
            sig[j] = np.std(y[:, j]) / s_snr[nm]
    if np.any(sig < 0) or not np.all(np.isfinite(sig)):
        raise InputError("noise standard deviations must be finite and >= 0", field="noise_std",
                         fix="give non-negative values")
    return y + rng.standard_normal(y.shape) * sig, sig
