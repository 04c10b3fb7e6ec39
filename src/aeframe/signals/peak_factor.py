r"""Phase optimization of multisines for a low relative peak factor (the engine of
:func:`aeframe.signals.oms.orthogonal_multisines`).

Every input is a cosine sum :math:`u(t_n) = \sum_k a_k\cos(2\pi k n/N + \phi_k)` sampled over one
period; the optimization works on all inputs at once (columns of one FFT) or one at a time:

1. iterative clipping (Van der Ouderaa, Schoukens & Renneboog, IEEE Trans. Instrum. Meas. 37,
   1988): clip below the peak, keep the phases of the clipped signal's spectrum;
2. an :math:`L_p` polish (Guillaume et al., IEEE Trans. Circuits Syst. 38, 1991): BFGS on the
   smooth :math:`L_p` norm of :math:`u - c` for growing even :math:`p` (with an offset :math:`c`
   the norm tends to half the peak-to-peak range, the RPF's numerator);
3. a minimax polish: the sampled peak-to-peak itself, minimized exactly by SLSQP as
   :math:`\min t` subject to :math:`|u(t_n) - c| \le t` on the samples near the extremes
   (the :math:`p \to \infty` limit of step 2, which BFGS cannot reach: the max is not smooth).
   Optionally each harmonic's power may move within a relative tolerance (total power fixed).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..core.errors import InputError


def relative_peak_factor(u: Any) -> np.ndarray:
    r"""Morelli's relative peak factor :math:`(\max u - \min u)/(2\sqrt 2\,\mathrm{rms}(u))` of
    each column of ``u`` (``(N,)`` or ``(N, m)``); 1 for a sinusoid sampled at its peaks."""
    x = np.asarray(u, dtype=float)
    x2 = x[:, None] if x.ndim == 1 else x
    rms = np.sqrt(np.mean(x2**2, axis=0))
    if np.any(rms == 0):
        raise InputError("an input is identically zero: it has no peak factor", field="u",
                         fix="give signals with some energy")
    r = (x2.max(axis=0) - x2.min(axis=0)) / (2 * np.sqrt(2) * rms)
    return r[0] if x.ndim == 1 else r


def schroeder_phases(power: Any) -> np.ndarray:
    r"""Schroeder's low-peak phases :math:`\phi_k = -2\pi\sum_{i<k}(k-i)p_i` for relative powers
    ``power`` (normalized here to sum 1) of consecutive harmonics; for equal powers this is
    :math:`-\pi k(k-1)/K`, the phases of :func:`aeframe.signals.inputs.multisine`."""
    p = np.asarray(power, dtype=float)
    p = p / p.sum()
    k = np.arange(p.size)
    # sum_{i<k} (k - i) p_i for every k at once: the lower-triangular (k - i) matrix times p
    lag = np.clip(k[:, None] - k[None, :], 0, None)
    return -2 * np.pi * (lag @ p)


def _synth(n: int, rows: np.ndarray, cols: np.ndarray, amp: np.ndarray, phi: np.ndarray,
           m: int) -> np.ndarray:
    """Samples ``(n, m)`` of the cosine sums whose harmonic ``rows[i]`` belongs to input
    ``cols[i]`` (one inverse real FFT of all inputs)."""
    X = np.zeros((n // 2 + 1, m), complex)
    X[rows, cols] = 0.5 * n * amp * np.exp(1j * phi)
    return np.fft.irfft(X, n=n, axis=0)


def _clip_iterations(n: int, rows: np.ndarray, cols: np.ndarray, amp: np.ndarray,
                     phi: np.ndarray, m: int, iterations: int) -> np.ndarray:
    """Iterative clipping: clip each input below its peak, keep only the phases of the clipped
    signal's spectrum at the input's harmonics; the best phases seen (per input) are returned."""
    best_phi, best = phi.copy(), relative_peak_factor(_synth(n, rows, cols, amp, phi, m))
    for it in range(iterations):
        u = _synth(n, rows, cols, amp, phi, m)
        r = relative_peak_factor(u)
        better = r < best
        if np.any(better):
            sel = better[cols]
            best_phi[sel], best[better] = phi[sel], r[better]
        peak = np.max(np.abs(u), axis=0)
        level = (0.85 + 0.13 * it / max(1, iterations - 1)) * peak   # clip less as it settles
        Xc = np.fft.rfft(np.clip(u, -level, level), axis=0)
        phi = np.angle(Xc[rows, cols])
    return best_phi


def _lp_polish(n: int, rows: np.ndarray, cols: np.ndarray, amp: np.ndarray, phi: np.ndarray,
               m: int, powers: Sequence[int]) -> np.ndarray:
    r"""Minimize :math:`\sum_j \frac1p\log\sum_n (u_j[n] - c_j)^p` (p even, growing) over the
    phases and an offset :math:`c_j` per input with BFGS. With the offset the norm approaches
    half the peak-to-peak range, the numerator of the RPF, rather than the largest magnitude.
    The phase gradient :math:`-a_k\,\mathrm{Im}(e^{j\phi_k}\overline{G_k})/\sum v^p`,
    :math:`G = \mathrm{FFT}(v^{p-1})`, :math:`v = u - c`, costs one FFT."""
    from scipy.optimize import minimize

    scale = np.sqrt(np.bincount(cols, amp**2, minlength=m) / 2)      # rms of each input
    nk = phi.size

    def fun(x: np.ndarray, p: int) -> tuple[float, np.ndarray]:
        v = _synth(n, rows, cols, amp, x[:nk], m) / scale - x[nk:]
        # (1/p) log sum v^p = log vmax + (1/p) log sum (v/vmax)^p: no overflow at any p
        vmax = np.max(np.abs(v), axis=0)
        r = v / vmax
        rp1 = r ** (p - 1)
        s = (rp1 * r).sum(axis=0)
        G = np.fft.rfft(rp1, axis=0)
        den = vmax * s
        g_phi = -(amp / scale[cols]) * np.imag(np.exp(1j * x[:nk]) * np.conj(G[rows, cols])) \
            / den[cols]
        g_c = -rp1.sum(axis=0) / den
        return float(np.sum(np.log(vmax) + np.log(s) / p)), np.r_[g_phi, g_c]

    best_phi = phi.copy()
    best = relative_peak_factor(_synth(n, rows, cols, amp, phi, m))
    x = np.r_[phi, np.zeros(m)]
    for p in powers:
        # BFGS needs a few steps per variable: 150 stopped flexwing's 104-harmonic inputs at
        # RPF 1.19 / 1.08 / 1.16 instead of 1.14 / 0.98 / 1.08
        res = minimize(fun, x, args=(p,), jac=True, method="BFGS",
                       options={"maxiter": max(150, 6 * nk), "gtol": 1e-9})
        x = res.x
        r = relative_peak_factor(_synth(n, rows, cols, amp, x[:nk], m))
        better = r < best
        if np.any(better):
            sel = better[cols]
            best_phi[sel], best[better] = x[:nk][sel], r[better]
    return best_phi


def _minimax_polish(n: int, k: np.ndarray, amp: np.ndarray, phi: np.ndarray,
                    power_tolerance: float = 0.0, end_tolerance: float | None = None,
                    rounds: int = 20, band: float = 0.5,
                    spread: int = 2) -> tuple[np.ndarray, np.ndarray]:
    r"""Minimize one input's sampled peak-to-peak exactly: SLSQP on

    .. math::

        \min_{\phi, c, t}\ t \quad\text{s.t.}\quad -t \le u(t_n; \phi) - c \le t

    for the samples within ``spread`` samples of a local extremum of :math:`u - c` beyond
    ``band`` times the half range, with the phases held within a trust region (0.3 rad, cut to
    a third when a round does not lower the sampled RPF: a long step moves the peaks off the
    constrained samples). The samples are refreshed each round, until three rounds in a row
    fail. With ``power_tolerance``
    :math:`\epsilon > 0` each amplitude may also move, :math:`a_k^2 \in [1-\epsilon, 1+\epsilon]`
    times its own, the total power (the rms) held fixed. With ``end_tolerance`` the start is
    pinned: :math:`u(t_0) = 0` stays (an equality constraint) and the last sample stays within
    ``end_tolerance`` times the peak (or the start's value, if larger) -- the polish then runs
    after the zero-start shift, on the samples the design returns, since a minimax optimum has
    many samples at the peak and a later fractional-sample shift would expose the peaks between
    them. Returns the phases and amplitudes of the lowest RPF seen (the start's if no round
    improved it)."""
    from scipy.optimize import minimize

    K = k.size
    rms = np.sqrt(np.sum(amp**2) / 2)
    a0 = amp / rms                                             # rms 1: t is O(1)
    free = power_tolerance > 0
    nz = np.zeros(K, int)

    def rpf_of(ph: np.ndarray, a: np.ndarray) -> tuple[float, np.ndarray]:
        u = _synth(n, k, nz, a, ph, 1)[:, 0]
        return float(np.ptp(u) / (2 * np.sqrt(2) * np.sqrt(np.mean(u**2)))), u

    ph, a = phi.copy(), a0.copy()
    best, u = rpf_of(ph, a)
    best_ph, best_a = ph.copy(), a.copy()
    nv = 2 * K if free else K
    amp_bounds = ([(a0[i] * np.sqrt(1 - power_tolerance), a0[i] * np.sqrt(1 + power_tolerance))
                   for i in range(K)] if free else [])
    total = float(np.sum(a0**2))
    step, fails = 0.3, 0
    E = (2 * np.pi / n) * np.outer([0, n - 1], k)             # the first and last sample
    end_bound = max(abs(u[-1]), (end_tolerance or 0.0) * np.max(np.abs(u)))

    def ends_of(z: np.ndarray) -> np.ndarray:
        return np.cos(E + z[:K]) @ (z[K:2 * K] if free else a0)

    def ends_jac(z: np.ndarray) -> np.ndarray:
        am = z[K:2 * K] if free else a0
        d = -np.sin(E + z[:K]) * am
        d = np.c_[d, np.cos(E + z[:K])] if free else d
        return np.c_[d, np.zeros((2, 2))]

    for _ in range(rounds):
        c0, t0 = 0.5 * (u.max() + u.min()), 0.5 * np.ptp(u)
        v = u - c0
        ext = ((v >= np.roll(v, 1)) & (v >= np.roll(v, -1))) | (
            (v <= np.roll(v, 1)) & (v <= np.roll(v, -1)))
        near = ext & (np.abs(v) > band * t0)
        act = np.flatnonzero(np.convolve(np.r_[near[-spread:], near, near[:spread]],
                                         np.ones(2 * spread + 1), "valid") > 0)
        A = (2 * np.pi / n) * np.outer(act, k)                 # (samples, K)
        one = np.ones(act.size)

        def cons(z: np.ndarray, A: np.ndarray = A) -> np.ndarray:
            am = z[K:2 * K] if free else a0
            w = np.cos(A + z[:K]) @ am - z[nv]
            return np.r_[z[nv + 1] - w, z[nv + 1] + w]

        def jac(z: np.ndarray, A: np.ndarray = A, one: np.ndarray = one) -> np.ndarray:
            am = z[K:2 * K] if free else a0
            arg = A + z[:K]
            d = -np.sin(arg) * am                              # du/dphi
            if free:
                d = np.c_[d, np.cos(arg)]                      # du/da
            return np.r_[np.c_[-d, one, one], np.c_[d, -one, one]]

        cs: list[dict[str, Any]] = [{"type": "ineq", "fun": cons, "jac": jac}]
        if end_tolerance is not None:
            cs += [{"type": "eq", "fun": lambda z: np.array([ends_of(z)[0]]),
                    "jac": lambda z: ends_jac(z)[:1]},
                   {"type": "ineq", "fun": lambda z: end_bound - np.array([1, -1]) * ends_of(z)[1],
                    "jac": lambda z: -np.array([[1.0], [-1.0]]) * ends_jac(z)[1:]}]
        if free:
            cs.append({"type": "eq", "fun": lambda z: np.array([np.sum(z[K:2 * K]**2) - total]),
                       "jac": lambda z: np.r_[np.zeros(K), 2 * z[K:2 * K], 0.0, 0.0][None, :]})
        z0 = np.r_[ph, a, c0, t0] if free else np.r_[ph, c0, t0]
        # a trust region on the phases: the peaks stay near the sampled extrema constrained
        bounds = [(p - step, p + step) for p in ph] + amp_bounds + [(None, None)] * 2
        res = minimize(lambda z: z[-1], z0, jac=lambda z: np.r_[np.zeros(nv + 1), 1.0],
                       constraints=cs, bounds=bounds, method="SLSQP",
                       options={"maxiter": 100, "ftol": 1e-12})
        ph_new = res.x[:K]
        a_new = np.clip(res.x[K:2 * K], *np.array(amp_bounds).T) if free else a0
        r, u_new = rpf_of(ph_new, a_new)
        if r < best - 1e-7:
            ph, a, u = ph_new, a_new, u_new
            best, best_ph, best_a = r, ph.copy(), a.copy()
            fails = 0
        else:                                                  # shrink the region and retry
            step, fails = step / 3, fails + 1
            if fails == 3:
                break
    return best_ph, best_a * rms


def _optimize_phases(n: int, rows: np.ndarray, cols: np.ndarray, amp: np.ndarray, m: int,
                     starts: Sequence[np.ndarray], iterations: int) -> list[list[np.ndarray]]:
    """Per input, the phases reached from every start by clipping and the L_p polish, lowest
    sampled RPF first (the caller shifts and minimax-polishes them).

    Run it with one BLAS thread (the caller does): scipy's BFGS updates its inverse Hessian with
    small dense matrix products, and OpenBLAS hands those to its thread pool, whose wake-ups
    on a loaded machine cost more than the products (flexwing's default input: 130-290 s at
    load 7-9 on 2 cores with threads, 11-13 s without)."""
    powers = (8, 32, 128, 512)
    one = [np.zeros(int(np.sum(cols == j)), int) for j in range(m)]
    found: list[list[np.ndarray]] = [[] for _ in range(m)]
    for start in starts:
        phi = _clip_iterations(n, rows, cols, amp, start, m, iterations)   # all inputs
        for j in range(m):      # the L_p problems are separate: one small BFGS per input
            sel = cols == j
            found[j].append(_lp_polish(n, rows[sel], one[j], amp[sel], phi[sel], 1, powers))
    out = []
    for j in range(m):
        sel = cols == j
        r = [relative_peak_factor(_synth(n, rows[sel], one[j], amp[sel], ph, 1))[0]
             for ph in found[j]]
        out.append([found[j][i] for i in np.argsort(r, kind="stable")])
    return out
