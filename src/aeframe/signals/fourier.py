r"""From time histories to the frequency domain: finite Fourier transforms and H1 estimates.

Finite Fourier transform
------------------------
For a record sampled at :math:`t_n = n\Delta t`, :math:`n = 0..N-1` (time measured from the first
sample), aeframe evaluates the finite Fourier integral

.. math::

    X(\omega) = \int_0^{T} x(t)\,e^{-j\omega t}\,dt

at arbitrary frequencies from the sum :math:`S(\omega) = \sum_n x_n e^{-j\omega n\Delta t}`,
computed either *directly* (one matrix product, vectorized over all frequencies) or by the
*chirp z-transform* (``scipy.signal.czt``, for uniformly spaced frequencies), with one of three
quadrature rules:

``"cubic"``
    The signal is interpolated by cubic polynomials and the integral over
    :math:`[0, (N-1)\Delta t]` is evaluated exactly: :math:`X = \Delta t\,[W(\theta) S +`
    end corrections from the first and last four samples:math:`]`, :math:`\theta = \omega\Delta t`
    (Press et al., *Numerical Recipes*, 2nd ed., Sec. 13.9). This is the accuracy improvement
    SIDPAC's ``fint`` makes over the plain sum (Morelli, NASA TM-110340, 1997): errors fall as
    :math:`\Delta t^4` for smooth signals instead of :math:`\Delta t` for the rectangle rule of a
    record that does not start and end at zero. Use it for measured (continuous) signals.
``"zoh"``
    Exact for a zero-order-held signal (constant on each :math:`[t_n, t_{n+1})`):
    :math:`X = S\,(1 - e^{-j\omega\Delta t})/(j\omega)`, integral over :math:`[0, N\Delta t]`.
``"rectangle"``
    :math:`X = \Delta t\,S`.

Which rule for which channel
----------------------------
For a sampled record of a linear system driven by a held input, the samples obey
:math:`Y_d = H_d(e^{j\omega\Delta t})U_d` exactly (:math:`U_d, Y_d` the plain sums), and by the
Poisson sum the sampled transfer function is the alias series
:math:`H_d U_d = \Delta t^{-1}\sum_k H(j\omega_k)\,U(\omega_k)`,
:math:`\omega_k = \omega + 2\pi k/\Delta t`, with :math:`U` the exact transform of the held
input. Its :math:`k = 0` term is the continuous relation, so transforming the outputs with
``"rectangle"`` and the input with its hold's exact rule gives
:math:`Z(\omega) = H(j\omega)U(\omega)` up to aliasing: a relative error
:math:`O((\omega\Delta t)^2/24)` when the command changes halfway between samples (``"zoh-mid"``,
aeframe's simulations). When it changes *at* the samples (``"zoh"``) the feed-through term
``D u`` is sampled at its jumps and leaves an :math:`O(\omega\Delta t/2)` error in outputs with
feed-through (``a_z``). Both are removed on the model side: the result's ``sample_time`` and
``input_hold`` metadata make fd-mle, fre and the frequency likelihood compare with the exact
response these transforms see, :math:`H_d(e^{j\omega\Delta t})/\eta(\omega)` (the hold's
factor :math:`\eta`, :mod:`aeframe.lti.held`), at every frequency below Nyquist. For measured
continuous channels every signal is transformed with ``"cubic"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core import extensions
from ..core.errors import DataError, InputError

QUADRATURES = ("cubic", "zoh", "zoh-mid", "rectangle")
METHODS = ("auto", "direct", "czt")

# ---------------------------------------------------------------------------------------------
# the sum S(omega)
# ---------------------------------------------------------------------------------------------


def _as_columns(x) -> tuple[np.ndarray, bool]:
    x = np.asarray(x)
    if x.ndim not in (1, 2) or x.shape[0] < 2:
        raise InputError(f"signal must be (n,) or (n, channels) with n >= 2, got shape {x.shape}",
                         field="x", fix="pass samples along the first axis")
    return (x[:, None], True) if x.ndim == 1 else (x, False)


def _check_freqs(omega) -> np.ndarray:
    w = np.atleast_1d(np.asarray(omega, dtype=float))
    if w.ndim != 1 or w.size == 0 or not np.all(np.isfinite(w)):
        raise InputError("frequencies must be a non-empty 1-D array of finite values (rad/s)",
                         field="omega", fix="pass e.g. numpy.linspace(0.5, 30, 200)")
    return w


def is_uniform(omega: np.ndarray, rtol: float = 1e-9) -> bool:
    """Whether ``omega`` is uniformly spaced (a chirp z-transform can evaluate it)."""
    w = np.asarray(omega, dtype=float)
    if w.size < 2:
        return True
    d = np.diff(w)
    return bool(np.all(np.abs(d - d[0]) <= rtol * max(abs(d[0]), np.max(np.abs(w)) * 1e-12)))


def dft_sum(x, dt: float, omega, method: str = "auto") -> np.ndarray:
    r"""The sum :math:`S(\omega) = \sum_{n=0}^{N-1} x_n e^{-j\omega n \Delta t}` at any frequencies.

    Parameters
    ----------
    x
        Samples, shape ``(N,)`` or ``(N, channels)``.
    dt
        Sample interval, s.
    omega
        Frequencies, rad/s (any order and spacing for ``"direct"``; uniformly spaced for
        ``"czt"``).
    method
        ``"direct"``: exact evaluation as one blocked matrix product. With
        :math:`n = pQ + m` the kernel factorizes,
        :math:`e^{-j\omega n\Delta t} = e^{-j\omega pQ\Delta t}e^{-j\omega m\Delta t}`, so only
        :math:`n_f(P + Q)` exponentials (:math:`Q \approx \sqrt N`) are computed and the
        :math:`n_f N` multiply-adds go to BLAS; no loop over frequencies. ``"czt"``: the chirp
        z-transform along the arc of the uniform grid (:math:`O((N + n_f)\log(N + n_f))`).
        ``"auto"``: ``"czt"`` for uniform grids, otherwise ``"direct"``.

    Returns
    -------
    numpy.ndarray
        Complex, shape ``(n_freq,)`` or ``(n_freq, channels)``.
    """
    xc, squeeze = _as_columns(x)
    w = _check_freqs(omega)
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}", field="method", fix=f"use one of {METHODS}")
    uniform = is_uniform(w)
    if method == "auto":
        method = "czt" if uniform and w.size > 1 else "direct"
    if method == "czt":
        if not uniform:
            raise InputError("the chirp z-transform needs uniformly spaced frequencies",
                             field="omega", fix="use method='direct' (or 'auto') for this grid")
        S = _czt_sum(xc, dt, w)
    else:
        S = _direct_sum(xc, dt, w)
    return S[:, 0] if squeeze else S


def _direct_sum(x: np.ndarray, dt: float, w: np.ndarray) -> np.ndarray:
    N, c = x.shape
    Q = max(1, int(np.ceil(np.sqrt(N))))
    P = int(np.ceil(N / Q))
    xp = np.zeros((P * Q, c), dtype=np.result_type(x, float))
    xp[:N] = x
    xr = xp.reshape(P, Q, c).transpose(1, 0, 2).reshape(Q, P * c)      # [m, (p, ch)]
    inner = np.exp(-1j * np.outer(w, np.arange(Q) * dt))              # (nf, Q)
    outer = np.exp(-1j * np.outer(w, np.arange(P) * (Q * dt)))         # (nf, P)
    blocks = (inner @ xr).reshape(w.size, P, c)                       # sum over m per block
    return np.einsum("fp,fpc->fc", outer, blocks)


def _czt_sum(x: np.ndarray, dt: float, w: np.ndarray) -> np.ndarray:
    from scipy.signal import czt

    step = (w[-1] - w[0]) / (w.size - 1) if w.size > 1 else 0.0
    # z_k = a * W^{-k} = exp(j (w0 + k step) dt); S(w_k) = sum_n x_n z_k^{-n}
    return czt(x, m=w.size, w=np.exp(-1j * step * dt), a=np.exp(1j * w[0] * dt), axis=0)


# ---------------------------------------------------------------------------------------------
# quadrature rules
# ---------------------------------------------------------------------------------------------


def _cubic_weights(theta: np.ndarray) -> tuple[np.ndarray, ...]:
    """``W`` and the end-correction coefficients ``alpha_0..3`` of Numerical Recipes Eq. 13.9.13
    (for the kernel ``exp(+i omega t)``); Taylor series below ``theta = 0.1`` (cancellation)."""
    th = np.asarray(theta, dtype=float)
    small = np.abs(th) < 0.1
    t = np.where(small, 0.5, th)                        # closed form only where it is accurate
    c, s, c2, s2 = np.cos(t), np.sin(t), np.cos(2 * t), np.sin(2 * t)
    t2, t4 = t * t, t**4
    W = (6 + t2) / (3 * t4) * (3 - 4 * c + c2)
    a0 = ((-42 + 5 * t2 + (6 + t2) * (8 * c - c2)) / (6 * t4)
          + 1j * (-12 * t + 6 * t2 * t + (6 + t2) * s2) / (6 * t4))
    a1 = (14 * (3 - t2) - 7 * (6 + t2) * c) / (6 * t4) + 1j * (30 * t - 5 * (6 + t2) * s) / (6 * t4)
    a2 = (-4 * (3 - t2) + 2 * (6 + t2) * c) / (3 * t4) + 1j * (-12 * t + 2 * (6 + t2) * s) / (3 * t4)
    a3 = (2 * (3 - t2) - (6 + t2) * c) / (6 * t4) + 1j * (6 * t - (6 + t2) * s) / (6 * t4)
    if np.any(small):
        u = th
        u2 = u * u
        u4, u6 = u2 * u2, u2 * u2 * u2
        sW = 1 - 11 * u4 / 720 + 23 * u6 / 15120
        s0 = ((-2 / 3 + u2 / 45 + 103 * u4 / 15120 - 169 * u6 / 226800)
              + 1j * u * (2 / 45 + 2 * u2 / 105 - 8 * u4 / 2835 + 86 * u6 / 467775))
        s1 = ((7 / 24 - 7 * u2 / 180 + 5 * u4 / 3456 - 7 * u6 / 259200)
              + 1j * u * (7 / 72 - u2 / 168 + 11 * u4 / 72576 - 13 * u6 / 5987520))
        s2_ = ((-1 / 6 + u2 / 45 - 5 * u4 / 6048 + u6 / 64800)
               + 1j * u * (-7 / 90 + u2 / 210 - 11 * u4 / 90720 + 13 * u6 / 7484400))
        s3 = ((1 / 24 - u2 / 180 + 5 * u4 / 24192 - u6 / 259200)
              + 1j * u * (7 / 360 - u2 / 840 + 11 * u4 / 362880 - 13 * u6 / 29937600))
        W = np.where(small, sW, W)
        a0, a1, a2, a3 = (np.where(small, sv, cv) for sv, cv in ((s0, a0), (s1, a1), (s2_, a2),
                                                                (s3, a3)))
    return W, a0, a1, a2, a3


def fourier_transform(x, dt: float, omega, quadrature: str = "cubic", method: str = "auto"
                      ) -> np.ndarray:
    r"""Finite Fourier transform :math:`\int x(t) e^{-j\omega t} dt` of a sampled record.

    Parameters
    ----------
    x
        Samples ``(N,)`` or ``(N, channels)``, real or complex; ``t = 0`` at the first sample.
    dt
        Sample interval, s.
    omega
        Frequencies, rad/s.
    quadrature
        ``"cubic"`` (end-corrected, for smooth measured signals; needs ``N >= 8``), ``"zoh"``
        (exact for held signals) or ``"rectangle"``; see the module docstring.
    method
        How the underlying sum is evaluated: ``"direct"``, ``"czt"`` or ``"auto"``
        (see :func:`dft_sum`).

    Returns
    -------
    numpy.ndarray
        ``(n_freq,)`` or ``(n_freq, channels)``, in signal units times seconds.
    """
    if quadrature not in QUADRATURES:
        raise InputError(f"unknown quadrature {quadrature!r}", field="quadrature",
                         fix=f"use one of {QUADRATURES}")
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0):
        raise InputError(f"dt must be > 0, got {dt!r}", field="dt", fix="give the sample interval")
    xc, squeeze = _as_columns(x)
    w = _check_freqs(omega)
    S = dft_sum(xc, dt, w, method)
    if quadrature == "rectangle":
        X = dt * S
    elif quadrature == "zoh-mid":
        X = (dt * np.sinc(w * dt / (2 * np.pi)))[:, None] * S        # centred pulse: real factor
    elif quadrature == "zoh":
        wd = w * dt
        small = np.abs(wd) < 1e-8
        hold = np.where(small, dt * (1 - 0.5j * wd),
                        -np.expm1(-1j * wd) / np.where(small, 1.0, 1j * w))
        X = hold[:, None] * S
    else:
        N = xc.shape[0]
        if N < 8:
            raise InputError(f"cubic quadrature needs at least 8 samples, got {N}", field="x",
                             fix="use quadrature='rectangle' for very short records")
        W, a0, a1, a2, a3 = _cubic_weights(w * dt)
        # kernel exp(-i w t): theta -> -theta, i.e. every alpha conjugated (W is even)
        head = (np.conj(a0)[:, None] * xc[0] + np.conj(a1)[:, None] * xc[1]
                + np.conj(a2)[:, None] * xc[2] + np.conj(a3)[:, None] * xc[3])
        tail = (a0[:, None] * xc[-1] + a1[:, None] * xc[-2] + a2[:, None] * xc[-3]
                + a3[:, None] * xc[-4])
        X = dt * (W[:, None] * S + head + np.exp(-1j * w * (N - 1) * dt)[:, None] * tail)
    return X[:, 0] if squeeze else X


# ---------------------------------------------------------------------------------------------
# time-series data -> frequency data
# ---------------------------------------------------------------------------------------------


def record_length(n: int, dt: float, quadrature: str) -> float:
    """Length of the integration interval: ``(N-1) dt`` for ``"cubic"``, ``N dt`` otherwise."""
    return (n - 1) * dt if quadrature == "cubic" else n * dt


def bin_frequencies(T: float, band: tuple[float, float]) -> np.ndarray:
    """The record's Fourier bins ``2 pi k / T`` (``k >= 1``) inside ``band`` (rad/s). At these
    frequencies white noise gives uncorrelated, equal-variance transforms and constant offsets
    (trims, biases) transform to zero."""
    lo, hi = float(band[0]), float(band[1])
    if not (0 <= lo < hi):
        raise InputError(f"band must satisfy 0 <= low < high, got {band}", field="band",
                         fix="give (omega_low, omega_high) in rad/s")
    dw = 2 * np.pi / T
    k = np.arange(max(1, int(np.ceil(lo / dw - 1e-9))), int(np.floor(hi / dw + 1e-9)) + 1)
    return k * dw


def usable_band(band: Any, dt: float, hold: str, src: str, given: bool = False
                ) -> tuple[float, float]:
    """The band (rad/s) of a record's Fourier transform, checked against its sampling: the one
    place for the check, whether the band is the input's, the data source's or the user's.

    The highest usable frequency is ``0.25/dt`` for held inputs (the quadrature's aliasing error
    ``O((w dt)^2 / 24)`` against the continuous response stays below 0.3 %; the sampled response
    of :mod:`aeframe.lti.held`, which the estimators use for such data, is exact beyond it, so a
    given band up to Nyquist is fitted without bias) and half the Nyquist frequency for measured signals
    (the cubic rule's error is ``O((w dt)^4)``). A band starting above it is an error; a default
    band is capped at it; a band the user gave (``given``) is used as given up to the Nyquist
    frequency ``pi/dt`` and refused beyond it (no bin there is a measurement).

    Raises
    ------
    DataError
        A band that starts above the usable frequency, or a given band reaching beyond Nyquist.
    """
    lo, hi = float(band[0]), float(band[1])
    cap = 0.25 / dt if hold != "none" else 0.5 * np.pi / dt
    nyquist = np.pi / dt
    where = (f"(Nyquist pi/dt = {nyquist:.4g} rad/s = {0.5 / dt:.4g} Hz at dt = {dt:g} s)")
    if lo >= cap:
        raise DataError(f"band {lo:g}-{hi:g} rad/s starts above the highest usable frequency "
                        f"{cap:.4g} rad/s of this record {where}", source=src, field="band",
                        fix=f"choose a band below {cap:.4g} rad/s, or record at a higher sample "
                            "rate")
    if given:
        if hi > nyquist * (1 + 1e-12):
            raise DataError(f"band {lo:g}-{hi:g} rad/s reaches above the Nyquist frequency of "
                            f"this record {where}: the transform has no information there",
                            source=src, field="band",
                            fix=f"choose a band below {cap:.4g} rad/s (the usable limit), or "
                                "record at a higher sample rate")
        return lo, hi
    return lo, min(hi, cap)


@extensions.provides("time_to_frequency")
def time_to_frequency(data: Any, omega=None, *, band: tuple[float, float] | None = None,
                      hold: str | None = None, method: str = "auto",
                      min_input: float = 1e-3, measured: list[str] | None = None):
    r"""Fourier-transform a :class:`~aeframe.core.data.TimeSeriesData` record (one or several
    commanded inputs, plus measured-variable inputs) into
    :class:`~aeframe.core.data.FrequencyResponseData` for output-error estimation in the frequency
    domain.

    The result holds the *empirical transfer function* :math:`Z_j(\omega)/U(\omega)` with
    per-point noise standard deviations :math:`\sigma_{V_j}/|U(\omega)|`. For any estimator that
    weights residuals by the inverse noise variance this is exactly output error on the
    transforms,

    .. math::

        \sum_k \frac{|Z_k/U_k - H(j\omega_k)|^2}{\sigma_V^2/|U_k|^2}
        = \sum_k \frac{|Z_k - H(j\omega_k)U_k|^2}{\sigma_V^2},

    so the estimate and its Fisher information are those of the output-error formulation, while
    the estimator only ever compares data with the model's frequency response. Conditions: one
    input, known exactly (output error); :math:`U \neq 0` where used (points with
    :math:`|U| <` ``min_input`` :math:`\max|U|` are dropped; they carry almost no information);
    white measurement noise, for which the transforms at the record's Fourier bins are
    independent with variance :math:`\sigma_V^2 = N\Delta t^2\sigma^2`. The finite transform of :math:`\dot x`
    adds :math:`x(0) - x(T)e^{-j\omega T}` terms (a record not ending at trim): on the record's
    bins ``fd-mle`` estimates them (:mod:`aeframe.estimation.transient`).

    Parameters
    ----------
    data
        The record (``TimeSeriesData``).
    omega
        Frequencies, rad/s; default: the Fourier bins inside ``band``.
    band
        ``(low, high)`` rad/s for the default grid, used as given up to the Nyquist frequency
        (:func:`usable_band`: beyond it, or starting above the usable frequency, an error). Default:
        ``data.metadata["band"]``, else the range where the input spectrum is within 10 % of its
        peak; either capped at :math:`0.25/\Delta t` for held inputs (aliasing error below 0.3 %)
        or at half the Nyquist frequency for measured ones.
    hold
        ``"zoh-mid"`` or ``"zoh"`` (held inputs, see :func:`aeframe.signals.simulation.hold_matrices`:
        outputs by the rectangle rule, the input by its exact rule) or ``"none"`` (measured
        continuous signals: every channel by end-corrected cubic quadrature). Default
        ``data.metadata.get("input_hold", "none")``.
    method
        Evaluation of the transforms: ``"auto"``, ``"direct"`` or ``"czt"``.
    min_input
        Relative input-magnitude threshold below which frequencies are dropped.
    measured
        Names of the record's inputs that are measured variables (a model's
        ``measured_inputs``: continuous signals, transformed by the cubic rule); every other
        input is commanded (held). See Notes.

    Notes
    -----
    ``noise_std`` is absolute when the record carries sensor noise levels (``data.noise_std``)
    and relative (sensor sigma 1) otherwise, flagged by ``metadata["noise_std_relative"]``;
    ``metadata["noise_profile"]`` tells estimators that the per-point profile matters even when
    they estimate the noise level.

    A record with one commanded input and measured variables (``V``, ``theta`` that a model
    takes as known inputs) gives the transfer function with respect to the commanded input, and
    ``metadata["input_ratios"]`` :math:`U_k/U_1` (``(n_freq, n_inputs - 1)``, names in
    ``metadata["ratio_inputs"]``): output error on the transforms is then
    :math:`Z/U_1 - (H_1 + \sum_k H_k U_k/U_1)`, with the same weights.

    A record with several commanded inputs (several control effectors excited at once) is
    referred, at each frequency, to the commanded input with the largest transform there,
    :math:`U_r(\omega)` (``metadata["reference_input"]``, an index per frequency): the data are
    :math:`Z/U_r` with noise :math:`\sigma_V/|U_r|`, and ``metadata["input_ratios"]`` holds
    :math:`U_k/U_r` for *every* input (``ratio_inputs`` names all of them), so output error is
    :math:`Z/U_r - \sum_k H_k U_k/U_r` -- still exactly
    :math:`\sum|Z - \sum_k H_k U_k|^2/\sigma_V^2`, and no frequency is lost where one input is
    silent (orthogonal multisines put each input's power on its own harmonics). Frequencies
    where every commanded input is below ``min_input`` of its peak are dropped.
    """
    from ..core.data import FrequencyResponseData, check_excited
    from .inputs import excited_band

    src = str(data.metadata.get("source", "time-series data"))
    check_excited(data)         # nothing varies: the same refusal as the time-domain estimators
    measured = list(measured or [])
    unknown = [m for m in measured if m not in data.input_names]
    if unknown:
        raise DataError(f"measured= names input(s) {unknown} the record does not have (its "
                        f"inputs are {data.input_names})", source=src, field="measured",
                        fix="name recorded inputs that are measured variables (V, theta)")
    commanded = [j for j, u in enumerate(data.input_names) if u not in measured]
    others = [j for j, u in enumerate(data.input_names) if u in measured]
    if not commanded:
        raise DataError(f"every input of the record ({data.input_names}) is named measured; "
                        "the transform needs a commanded input", source=src, field="measured",
                        fix="leave the control effectors out of measured=")
    hold = hold or str(data.metadata.get("input_hold", "none"))
    if hold not in ("zoh-mid", "zoh", "none"):
        raise InputError(f"unknown hold {hold!r}", field="hold",
                         fix="use 'zoh-mid', 'zoh' or 'none'")
    q_out, q_in = ("cubic", "cubic") if hold == "none" else ("rectangle", hold)
    n, dt = data.t.size, data.dt
    T = record_length(n, dt, q_out)
    if omega is None:
        given = band is not None
        if band is None:
            if not data.metadata.get("band"):
                bands = [excited_band(data.inputs[:, j], dt, 0.1) for j in commanded
                         if np.ptp(data.inputs[:, j]) > 0] or [excited_band(
                             data.inputs[:, commanded[0]], dt, 0.1)]
                band = (min(b[0] for b in bands), max(b[1] for b in bands))
            else:
                band = data.metadata["band"]
        band = usable_band(band, dt, hold, src, given)
        w = bin_frequencies(T, band)
    else:
        w = _check_freqs(omega)
        if np.any(w <= 0):
            raise DataError("frequencies must be > 0 (omega = 0 carries the trims and biases, not "
                            "the dynamics)", source=src, field="omega", fix="drop omega <= 0")
    if w.size < 2:
        raise DataError(f"only {w.size} frequency point(s) in band {band} for a {T:g} s record",
                        source=src, field="band", fix="widen the band or use a longer record")
    w, U, Z, keep, extra = _referred_transforms(data, commanded, others, w, dt, q_in, q_out,
                                                method, min_input, src)
    relative = data.noise_std is None
    sigma = (np.ones(data.outputs.shape[1]) if relative
             else np.broadcast_to(np.asarray(data.noise_std, dtype=float),
                                  (data.outputs.shape[1],)))
    sigma_v = np.maximum(sigma, 1e-300) * dt * np.sqrt(n)          # std of each transform
    H = Z / U[:, None]
    std = sigma_v[None, :] / np.abs(U)[:, None]
    meta = {k: v for k, v in data.metadata.items()
            if k not in ("states", "true_states", "w_g", "band")}
    meta.update({"source": f"Fourier transform of {src}", "transform": "empirical transfer function",
                 "input_hold": hold, "quadrature": {"outputs": q_out, "input": q_in},
                 "record_length": T, "n_samples": n, "sample_time": dt, "noise_profile": True,
                 "noise_std_relative": relative, "n_dropped": int((~keep).sum()),
                 "input_transform": U, **extra,
                 # which inputs were measured (cubic rule: the model's continuous response)
                 # and which held (the sampled response), core.sampling.measured_columns
                 "measured_inputs": [data.input_names[j] for j in others]})
    j0 = commanded[0]
    return FrequencyResponseData(w, H[:, :, None], data.output_names, [data.input_names[j0]],
                                 data.output_units, [(data.input_units or [""] * (j0 + 1))[j0]],
                                 noise_std=std[:, :, None],
                                 metadata=meta)


def _referred_transforms(data: Any, commanded: list[int], others: list[int], w: np.ndarray,
                         dt: float, q_in: str, q_out: str, method: str, min_input: float,
                         src: str):
    """The transforms :func:`time_to_frequency` divides: the frequencies kept, the reference
    input's transform ``U`` at each (see its Notes), the outputs' ``Z``, the keep mask over the
    requested frequencies, and the input ratios of the other inputs (metadata)."""
    # (nf, n_cmd); one commanded input transformed as a vector, exactly as before several existed
    Uc = (fourier_transform(data.inputs[:, commanded[0]], dt, w, q_in, method)[:, None]
          if len(commanded) == 1 else fourier_transform(data.inputs[:, commanded], dt, w, q_in,
                                                        method))
    Z = fourier_transform(data.outputs, dt, w, q_out, method)
    peak = np.max(np.abs(Uc), axis=0)
    strong = np.abs(Uc) >= min_input * np.where(peak > 0, peak, np.inf)
    keep = strong.any(axis=1)
    if keep.sum() < 2:
        raise DataError("the input has (almost) no energy at the requested frequencies",
                        source=src, field="omega", fix="choose frequencies the maneuver excites")
    w, Uc, Z = w[keep], Uc[keep], Z[keep]
    # the reference input at each frequency: the commanded one strongest there, relative to its
    # own peak (one commanded input: always it, the single-input transform unchanged)
    ref = (np.zeros(w.size, dtype=int) if len(commanded) == 1
           else np.argmax(np.abs(Uc) / np.where(peak > 0, peak, np.inf), axis=1))
    U = Uc[np.arange(w.size), ref]
    extra: dict[str, Any] = {}
    if len(commanded) > 1:
        Uall = np.empty((w.size, len(data.input_names)), dtype=complex)
        Uall[:, commanded] = Uc
        if others:
            Uall[:, others] = fourier_transform(data.inputs[:, others], dt, w, "cubic", method)
        extra = {"input_ratios": Uall / U[:, None], "ratio_inputs": list(data.input_names),
                 "reference_input": np.asarray(commanded)[ref]}
    elif others:
        # further (measured) inputs: continuous signals, by the cubic rule; their transforms
        # relative to the commanded input's, so that Z/U = H_1 + sum_k H_k U_k/U (see Notes)
        Uk = fourier_transform(data.inputs[:, others], dt, w, "cubic", method)
        extra = {"input_ratios": Uk / U[:, None],
                 "ratio_inputs": [data.input_names[j] for j in others]}
    return w, U, Z, keep, extra


# ---------------------------------------------------------------------------------------------
# spectral (H1) estimate
# ---------------------------------------------------------------------------------------------


@extensions.provides("h1_estimate")
def h1_estimate(data: Any, nperseg: int | None = None, noverlap: int | None = None,
                window: str = "hann", band: tuple[float, float] | None = None,
                min_coherence: float = 0.0):
    r"""H1 frequency-response estimate with Welch averaging, and the coherence.

    :math:`\hat H_1 = \hat G_{uy}/\hat G_{uu}`, :math:`\gamma^2 = |\hat G_{uy}|^2/(\hat G_{uu}
    \hat G_{yy})` from ``scipy.signal.csd``/``welch`` (windowed, overlapped segments). The
    random error of the estimate (Bendat & Piersol) gives the per-point noise level
    ``noise_std`` :math:`= |\hat H|\sqrt{(1-\gamma^2)/(\gamma^2 n_d)}` (:math:`n_d` segments;
    aeframe's convention :math:`E|n|^2 = \sigma^2`).

    Parameters
    ----------
    data
        Single-input ``TimeSeriesData``.
    nperseg, noverlap
        Segment length (default: an eighth of the record) and overlap (default half).
    band
        Keep frequencies in ``(low, high)`` rad/s (default: all but 0).
    min_coherence
        Drop points with coherence below this value.

    Returns
    -------
    FrequencyResponseData
        ``metadata["coherence"]`` holds :math:`\gamma^2` per point and output.
    """
    from scipy.signal import csd, welch

    from ..core.data import FrequencyResponseData

    src = str(data.metadata.get("source", "time-series data"))
    if data.inputs.shape[1] != 1:
        raise DataError("H1 estimation here handles one input", source=src, field="input_names",
                        fix="select one input channel")
    n = data.t.size
    nperseg = int(nperseg or max(16, n // 8))
    if not 8 <= nperseg <= n:
        raise InputError(f"nperseg must be between 8 and the record length {n}, got {nperseg}",
                         field="nperseg", fix="choose a shorter segment")
    noverlap = nperseg // 2 if noverlap is None else int(noverlap)
    fs = 1.0 / data.dt
    u = data.inputs[:, 0]
    f, Guu = welch(u, fs, window=window, nperseg=nperseg, noverlap=noverlap)
    _, Guy = csd(u[:, None], data.outputs, fs, window=window, nperseg=nperseg, noverlap=noverlap,
                 axis=0)
    _, Gyy = welch(data.outputs, fs, window=window, nperseg=nperseg, noverlap=noverlap, axis=0)
    w = 2 * np.pi * f
    lo, hi = band if band is not None else (0.0, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        H = Guy / Guu[:, None]
        coh = np.abs(Guy) ** 2 / (Guu[:, None] * Gyy)
    keep = (w > 0) & (w >= lo) & (w <= hi) & (Guu > 0) & np.all(np.isfinite(H), axis=1)
    keep &= np.all(coh >= min_coherence, axis=1)
    if keep.sum() < 2:
        raise DataError("fewer than 2 usable frequencies in the H1 estimate", source=src,
                        field="band", fix="widen the band, lower min_coherence or nperseg")
    n_d = 1 + (n - nperseg) // (nperseg - noverlap)
    H, coh, w = H[keep], np.clip(coh[keep], 1e-12, 1.0), w[keep]
    std = np.abs(H) * np.sqrt(np.maximum(1.0 - coh, 1e-12) / (coh * n_d))
    std = np.maximum(std, 1e-12 * np.max(np.abs(H)))
    meta = {"source": f"H1 estimate of {src}", "transform": "H1 (Welch)", "n_segments": n_d,
            "coherence": coh}
    return FrequencyResponseData(w, H[:, :, None], data.output_names, data.input_names,
                                 data.output_units, data.input_units, noise_std=std[:, :, None],
                                 metadata=meta)
