r"""The frequency response a sampled record of a held input sees, exactly (one idea: the exact
sampled-data transfer function, divided by the hold).

A record of :math:`N` samples :math:`y_n = y(n\Delta t)` of a continuous system driven by a
*held* input (a zero-order hold: constant between command changes) is exactly the discrete
system of :func:`aeframe.lti.discrete.sample` -- :math:`x_{n+1} = \Phi x_n + \Gamma_0 u_{n-k}
+ \Gamma_1 u_{n-k-1}`, :math:`y_n = C x_n + D u_{n-k-[f>0]}` for the total delay
:math:`\tau = (k + f)\Delta t` of each input (a transport delay plus the hold's own offset:
``"zoh"`` changes the command at the samples, offset 0; ``"zoh-mid"`` halfway between them,
offset :math:`-\Delta t/2`). Summing the recursion against :math:`z^{-n}`,
:math:`z = e^{j\omega\Delta t}`, gives for the plain sums :math:`Y_d = \sum y_n z^{-n}`,
:math:`U_d = \sum u_n z^{-n}`

.. math::

    Y_d = H_d(z)\,U_d + C(zI - \Phi)^{-1} z\,(x_0 - z^{-N}x_N) + \text{(input end terms)},\qquad
    H_d(z) = C(zI - \Phi)^{-1}\big(\Gamma_0 z^{-k} + \Gamma_1 z^{-k-1}\big) + D z^{-k-[f>0]},

with no approximation. The data compare the rectangle rule :math:`\Delta t\,Y_d` of the
outputs with the *exact* transform of the held input, :math:`U(\omega) = \Delta t\,
\eta(\omega)\,U_d` with the hold's factor (:func:`hold_factor`)

.. math::

    \eta_{zoh}(\omega) = \frac{1 - e^{-j\omega\Delta t}}{j\omega\Delta t}
    = e^{-j\omega\Delta t/2}\,\mathrm{sinc}\frac{\omega\Delta t}{2},\qquad
    \eta_{zoh\text{-}mid}(\omega) = \mathrm{sinc}\frac{\omega\Delta t}{2}

(the transform of one held pulse, :math:`\int e^{-j\omega t}dt` over :math:`[0, \Delta t]`
or :math:`[-\Delta t/2, \Delta t/2]`, over :math:`\Delta t`). So the response the data see is
:math:`H_{seen}(\omega) = H_d(e^{j\omega\Delta t})/\eta(\omega)`, exactly, at every
frequency below Nyquist; the continuous :math:`H(j\omega)e^{-j\omega\tau}` is its limit for
:math:`\omega\Delta t \to 0`: off by the alias series, :math:`O((\omega\Delta t)^2/24)` for
``"zoh-mid"``, but :math:`O(\omega\Delta t/2)` for ``"zoh"`` in outputs with feed-through
(the feed-through term is :math:`D e^{j\omega\Delta t/2}/\mathrm{sinc}(\omega\Delta t/2)`
instead of :math:`D`: 12.5 % at :math:`\omega\Delta t = 0.25`). Above Nyquist
(:math:`\omega > \pi/\Delta t`) a sampled record has no information and the hold factor has
zeros (:math:`\omega\Delta t = 2\pi k`): :func:`held_response` refuses those frequencies.
The response applies to *held* inputs only: a measured, continuous input transformed by the
cubic rule (:func:`aeframe.signals.fourier.time_to_frequency`'s ``measured=``) sees the
continuous response, and ``Model.frequency_response(..., measured_inputs=...)`` gives those
columns that.
On the record's own Fourier bins (:math:`z^N = 1`) the second term is
:math:`C(zI - \Phi)^{-1}z\,\Delta x` with one vector :math:`\Delta x = x_0 - x_N`: the
discrete transient (:mod:`aeframe.estimation.transient`). The input end terms vanish for a
record that starts and ends at its held trim (they are of the transient's form for the state
part).

Sensitivities are exact: with :math:`R = (zI - \Phi)^{-1}`, :math:`X = R\,G(z)`,
:math:`G(z) = \Gamma_0 z^{-k} + \Gamma_1 z^{-k-1}`,

.. math::

    H_d' = C' X + C R\,\Phi' X + C R\,G'(z) + D' z^{-k-[f>0]},\qquad
    \frac{\partial H_d}{\partial\tau_j} = C R\,\frac{\partial\Gamma_0}{\partial\tau_j}
    \big(z^{-k} - z^{-k-1}\big),

:math:`\Phi', \Gamma_0', \Gamma_1'` and :math:`\partial\Gamma_0/\partial\tau` from the Van Loan
exponentials of :func:`aeframe.lti.discrete.sample` (the one discretization); the feed-through
is piecewise constant in the delay (derivative zero between whole samples). Everything is
vectorized over parameter sets and frequencies (one batched inverse of :math:`zI - \Phi`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..core.errors import InputError
from .discrete import sample, zoh_sensitivities

__all__ = ["HOLDS", "check_below_nyquist", "hold_factor", "HeldResponse", "held_response",
           "discrete_resolvent"]

#: the holds whose records :func:`held_response` describes exactly, and each one's offset (in
#: samples) of the command change from the sample instants
HOLDS = {"zoh": 0.0, "zoh-mid": -0.5}


def _check_hold(hold: str) -> float:
    if hold not in HOLDS:
        raise InputError(f"unknown input hold {hold!r} for a sampled response", field="input_hold",
                         fix=f"use one of {tuple(HOLDS)}")
    return HOLDS[hold]


def check_below_nyquist(omega: np.ndarray, dt: float) -> None:
    """Refuse frequencies above the Nyquist frequency ``pi/dt`` of a sampled record (named
    :class:`InputError`): a sampled record has no information there (its transforms repeat
    the aliases), and the hold factor vanishes at ``omega dt = 2 pi k`` (the response would
    be a division by zero: ~3e16 for C2 at ``2 pi/dt``)."""
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        return                  # not a sample interval: :func:`sample` names that error
    if not (np.isfinite(dt) and dt > 0):
        return
    w = np.asarray(omega, dtype=float)
    nyquist = np.pi / dt
    # the Nyquist bin itself is a record's own (a real DFT's last bin; z = -1, the hold factor
    # 2/pi or larger): exact there, as usable_band in signals/fourier.py allows it too
    if w.size and np.max(np.abs(w)) > nyquist * (1 + 1e-12):
        raise InputError(f"frequencies up to {np.max(np.abs(w)):.6g} rad/s lie above the Nyquist "
                         f"frequency pi/dt = {nyquist:.6g} rad/s of a record sampled every "
                         f"{dt:g} s: a sampled record has no information there",
                         field="omega",
                         fix=f"use frequencies below {nyquist:.6g} rad/s (the usable limit of "
                             f"held data is 0.25/dt = {0.25 / dt:.6g} rad/s), or omit "
                             "sample_time for the continuous response")


def hold_factor(omega: np.ndarray, dt: float, hold: str) -> np.ndarray:
    r"""The exact transform of a held signal over :math:`\Delta t` times the plain sum of its
    samples: :math:`\eta(\omega)` of the module docstring, ``(n_freq,)`` complex."""
    _check_hold(hold)
    wd = np.asarray(omega, dtype=float) * float(dt)
    if hold == "zoh-mid":
        return np.sinc(wd / (2 * np.pi)).astype(complex)
    small = np.abs(wd) < 1e-8
    return np.where(small, 1 - 0.5j * wd, -np.expm1(-1j * wd) / np.where(small, 1.0, 1j * wd))


@dataclass
class HeldResponse:
    """Result of :func:`held_response`.

    Attributes
    ----------
    H
        ``(b, n_freq, p, m)``: :math:`H_d(e^{j\\omega\\Delta t})/\\eta(\\omega)`.
    dH
        ``(b, n_freq, p, m, k)`` parameter derivatives, or ``None``.
    dH_ddelay
        ``(b, n_freq, p, m)``: column *j* is :math:`\\partial H[..., j]/\\partial\\tau_j`, or
        ``None``.
    """

    H: np.ndarray
    dH: np.ndarray | None = None
    dH_ddelay: np.ndarray | None = None


def held_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt: float,
                  omega: np.ndarray, delay: np.ndarray | None = None, hold: str = "zoh-mid", *,
                  dA: np.ndarray | None = None, dB: np.ndarray | None = None,
                  dC: np.ndarray | None = None, dD: np.ndarray | None = None,
                  delay_sensitivity: bool = False) -> HeldResponse:
    r"""The response a record sampled every ``dt`` with held, delayed inputs sees (module).

    Parameters
    ----------
    A, B, C, D
        ``(b, n, n)``, ``(b, n, m)``, ``(b, p, n)``, ``(b, p, m)`` (or without the batch axis).
    dt
        Sample interval, s.
    omega
        Frequencies, rad/s, ``(n_freq,)``.
    delay
        Transport delay of each input in s, ``(m,)`` or ``(b, m)`` (the hold's offset is added
        here); default none.
    hold
        ``"zoh"`` or ``"zoh-mid"`` (:data:`HOLDS`).
    dA, dB, dC, dD
        Parameter derivatives ``(b, k, ...)`` or ``(k, ...)`` (shared): give them for ``dH``.
    delay_sensitivity
        Also :math:`\partial H/\partial\tau`.

    Returns
    -------
    HeldResponse
    """
    offset = _check_hold(hold) * float(dt)
    check_below_nyquist(omega, dt)
    A = np.asarray(A, dtype=float)
    b = A.shape[0] if A.ndim == 3 else 1
    m = np.shape(B)[-1]
    tau = np.zeros((b, m)) if delay is None else np.broadcast_to(
        np.asarray(delay, dtype=float), (b, m))
    derivs = any(x is not None for x in (dA, dB, dC, dD))
    # a balanced state basis (the response is invariant): e^{A dt} of a badly scaled A (modal
    # coordinates beside angles) loses digits that zI - Phi, a difference of numbers near 1,
    # would magnify
    sc = _balancing(A)
    A, B, C = A * (1 / sc)[:, None] * sc, B * (1 / sc)[:, None], C * sc
    if dA is not None:
        dA = np.asarray(dA, dtype=float) * (1 / sc)[:, None] * sc
    if dB is not None:
        dB = np.asarray(dB, dtype=float) * (1 / sc)[:, None]
    if dC is not None:
        dC = np.asarray(dC, dtype=float) * sc
    # the dense route: its Phi' and Gamma' are what the response needs (the modal route keeps
    # them in the eigenbasis)
    sys = sample(A, B, C, D, dt, tau + offset, dA=dA, dB=dB, dC=dC, dD=dD,
                 delay_sensitivity=delay_sensitivity, method="dense")
    w = np.asarray(omega, dtype=float)
    wd = w * sys.dt
    # z^{-k}, z^{-k-1} and the feed-through's z^{-k-[f>0]} per set, frequency and input
    z0 = np.exp(-1j * wd[None, :, None] * sys.shift[:, None, :])           # (b, f, m)
    z1 = z0 * np.exp(-1j * wd)[None, :, None]
    zf = np.where((sys.frac > 0)[:, None, :], z1, z0)
    eta = hold_factor(w, sys.dt, hold)[None, :, None, None]
    Gz = sys.Gamma0[:, None] * z0[:, :, None, :] + sys.Gamma1[:, None] * z1[:, :, None, :]
    R = _resolvent(sys.Phi, wd)                                            # (b, f, n, n)
    X = R @ Gz                                                             # (b, f, n, m)
    H = (sys.C[:, None] @ X + sys.D[:, None] * zf[:, :, None, :]) / eta
    out = HeldResponse(H)
    if not (derivs or delay_sensitivity):
        return out
    W = sys.C[:, None] @ R                                                 # C R: (b, f, p, n)
    if derivs:
        assert sys.dPhi is not None and sys.dGamma0 is not None and sys.dGamma1 is not None
        assert sys.dC is not None and sys.dD is not None
        b, k, n = sys.dPhi.shape[:3]
        f, p, m = X.shape[1], W.shape[2], X.shape[-1]
        # large matrix products, batched over the sets only (not over sets x parameters x
        # frequencies of tiny ones): columns (frequency, input), rows (parameter, state)
        Xc = np.moveaxis(X, 1, 2).reshape(b, n, f * m)                     # (b, n, f m)
        PX = (sys.dPhi.reshape(b, k * n, n) @ Xc).reshape(b, k, n, f, m)
        Y = np.moveaxis(PX, 3, 1)                                          # (b, f, k, n, m)
        Y = Y + (sys.dGamma0[:, None] * z0[:, :, None, None, :]
                 + sys.dGamma1[:, None] * z1[:, :, None, None, :])
        Y = np.moveaxis(Y, 2, 3).reshape(b, f, n, k * m)
        dH = (W @ Y).reshape(b, f, p, k, m)                                # C R (Phi' X + G')
        CX = (sys.dC.reshape(b, k * p, n) @ Xc).reshape(b, k, p, f, m)
        dH = dH + np.moveaxis(CX, (1, 3), (3, 1))                          # C' X
        dH = dH + (np.swapaxes(sys.dD, 1, 2)[:, None] * zf[:, :, None, None, :])
        out.dH = np.moveaxis(dH, 3, 4) / eta[..., None]
    if delay_sensitivity:
        g = sys.dGamma0_dtau
        assert g is not None
        out.dH_ddelay = (W @ g[:, None]) * (z0 - z1)[:, :, None, :] / eta
    return out


def _balancing(A: np.ndarray) -> np.ndarray:
    """Powers of two ``s`` (``(n,)``) that balance the first system's ``A``: ``S^-1 A S``,
    ``S = diag(s)``, has rows and columns of comparable norms (LAPACK's ``gebal``; one scaling
    for the batch, whose sets differ by parameter steps)."""
    A = np.asarray(A, dtype=float)
    A0 = A[(0,) * (A.ndim - 2)]
    # no states (a static gain): nothing to balance, and LAPACK's gebal refuses a 0 x 0 matrix
    if A0.shape[0] == 0 or not np.all(np.isfinite(A0)):
        return np.ones(A0.shape[0])
    _, (sc, _) = scipy.linalg.matrix_balance(A0, permute=False, separate=True)
    return np.asarray(sc, dtype=float)


def _resolvent(Phi: np.ndarray, wd: np.ndarray) -> np.ndarray:
    """``(e^{j w dt} I - Phi)^{-1}``, ``(b, f, n, n)``, one batched inverse."""
    n = Phi.shape[-1]
    M = np.exp(1j * wd)[None, :, None, None] * np.eye(n) - Phi[:, None]
    return np.linalg.inv(M)


def discrete_resolvent(A: np.ndarray, dt: float, omega: np.ndarray,
                       dA: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    r"""``(R, Phi, dPhi)`` of one system: :math:`R = (e^{j\omega\Delta t}I - \Phi)^{-1}`
    ``(n_freq, n, n)``, :math:`\Phi = e^{A\Delta t}` and its parameter derivatives ``(k, n, n)``
    when ``dA`` ``(k, n, n)`` is given (the discrete transient's basis, module docstring)."""
    A = np.asarray(A, dtype=float)
    n = A.shape[-1]
    zero_b = np.zeros((1, n, 1))
    sc = _balancing(A)                         # as in held_response; undone on the way out
    A = A * (1 / sc)[:, None] * sc
    if dA is not None:
        dA = np.asarray(dA, dtype=float) * (1 / sc)[:, None] * sc
    if dA is None:
        Phi, _, _, _ = zoh_sensitivities(A[None], zero_b, np.zeros((1, 0, n, n)),
                                         np.zeros((1, 0, n, 1)), dt)
        dPhi = None
    else:
        dA = np.asarray(dA, dtype=float)
        Phi, _, dP, _ = zoh_sensitivities(A[None], zero_b, dA[None],
                                          np.zeros((1, dA.shape[0], n, 1)), dt)
        dPhi = dP[0] * sc[:, None] * (1 / sc)
    wd = np.asarray(omega, dtype=float) * float(dt)
    R = _resolvent(Phi, wd)[0] * sc[:, None] * (1 / sc)
    return R, Phi[0] * sc[:, None] * (1 / sc), dPhi
