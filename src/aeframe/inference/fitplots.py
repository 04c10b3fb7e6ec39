"""Figures of a fit against its data: measured vs model time histories, residuals with their
autocorrelation band, measured vs model Bode with coherence (the flight-test engineer's checks)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .plotting import _label_bode_axes, _mpl


def _channel_label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def plot_time_fit(check: Any, title: str | None = None):
    """Measured vs model time histories, one row per output channel, the input on top.

    Parameters
    ----------
    check
        A :class:`~aeframe.inference.validation.RecordCheck` (the model run on a record's input).
    title
        Figure title.

    Returns
    -------
    (figure, axes)
    """
    plt = _mpl()
    p, m = len(check.output_names), len(check.input_names)
    fig, ax = plt.subplots(m + p, 1, figsize=(9.0, 1.9 * (m + p) + 0.6), sharex=True,
                           squeeze=False)
    ax = ax[:, 0]
    for i, name in enumerate(check.input_names):
        ax[i].plot(check.t, check.inputs[:, i], color="k", lw=1.0)
        ax[i].set_ylabel(_channel_label(name, "rad"))
        ax[i].set_title("input (measured)", fontsize=9, loc="left")
    for j, (name, unit) in enumerate(zip(check.output_names, check.output_units, strict=True)):
        a = ax[m + j]
        a.plot(check.t, check.measured[:, j], color="C0", lw=1.0, label="measured")
        a.plot(check.t, check.predicted[:, j], color="C1", lw=1.2, ls="--", label="model")
        mt = check.metrics[name]
        a.set_title(f"fit {mt['fit_percent']:.1f} %, Theil U {mt['theil']:.3f}, "
                    f"RMS residual {mt['rms']:.3g}", fontsize=9, loc="left")
        a.set_ylabel(_channel_label(name, unit))
    ax[m].legend(fontsize=8, loc="upper right")
    ax[-1].set_xlabel("time, s")
    for a in ax:
        a.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig, ax


def plot_residuals(check: Any, max_lag: int | None = None, title: str | None = None):
    """Residual time histories and their autocorrelation with the 95 % whiteness band.

    Parameters
    ----------
    check
        A :class:`~aeframe.inference.validation.RecordCheck`.
    max_lag
        Largest autocorrelation lag (samples; see
        :func:`~aeframe.inference.validation.residual_autocorrelation`).
    title
        Figure title.

    Returns
    -------
    (figure, axes)
        Axes ``(n_out, 2)``: residual vs time, autocorrelation vs lag (s).
    """
    from .validation import residual_autocorrelation

    plt = _mpl()
    e = check.residuals
    lags, acf, band = residual_autocorrelation(e, max_lag)
    dt = float(np.mean(np.diff(check.t)))
    p = len(check.output_names)
    fig, ax = plt.subplots(p, 2, figsize=(10.0, 2.1 * p + 0.6), squeeze=False)
    for j, (name, unit) in enumerate(zip(check.output_names, check.output_units, strict=True)):
        ax[j, 0].plot(check.t, e[:, j], color="C3", lw=0.9)
        ax[j, 0].axhline(0.0, color="k", lw=0.6)
        ax[j, 0].set_ylabel(_channel_label(f"residual {name}", unit))
        ax[j, 1].vlines(lags * dt, 0.0, acf[:, j], color="C0", lw=1.0)
        ax[j, 1].axhspan(-band, band, color="0.8", alpha=0.6, label="95 % band (white)")
        ax[j, 1].axhline(0.0, color="k", lw=0.6)
        ax[j, 1].set_ylim(-1.05, 1.05)
        ax[j, 1].set_ylabel(f"autocorr. {name}")
        for a in ax[j]:
            a.grid(True, alpha=0.3)
    ax[0, 1].legend(fontsize=8, loc="upper right")
    ax[-1, 0].set_xlabel("time, s")
    ax[-1, 1].set_xlabel("lag, s")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig, ax


def plot_frequency_fit(check: Any, title: str | None = None, coherence: Any = None):
    """Measured vs model Bode plot per output, with the coherence underneath when known.

    Parameters
    ----------
    check
        A :class:`~aeframe.inference.validation.FrequencyCheck`.
    title
        Figure title.
    coherence
        ``(omega, gamma2)`` with ``gamma2`` ``(n, n_out)`` on its own grid (e.g. an H1 estimate
        of the record); default ``check.coherence`` on the check's grid.

    Returns
    -------
    (figure, axes)
        Axes ``(2, n_out)`` or ``(3, n_out)`` with a coherence row.
    """
    plt = _mpl()
    outs = list(check.output_names)
    coh = coherence if coherence is not None else (
        None if check.coherence is None else (check.omega, check.coherence))
    rows = 3 if coh is not None else 2
    fig, ax = plt.subplots(rows, len(outs), figsize=(4.2 * len(outs), 2.8 * rows), sharex=True,
                           squeeze=False)
    for j, name in enumerate(outs):
        hm, hp = check.measured[:, j], check.predicted[:, j]
        # the model's phase unwrapped, the measured phase placed within 180 deg of it: scattered
        # measured points cannot be unwrapped on their own
        ph_model = np.unwrap(np.angle(hp))
        with np.errstate(divide="ignore", invalid="ignore"):
            ph_meas = ph_model + np.angle(hm / np.where(hp != 0, hp, 1.0))
        for h, ph, lab, sty in ((hm, ph_meas, "measured", {"color": "C0", "marker": ".",
                                                           "ls": "none", "ms": 3}),
                                (hp, ph_model, "model", {"color": "C1", "lw": 1.3})):
            ax[0, j].semilogx(check.omega, 20 * np.log10(np.maximum(np.abs(h), 1e-300)),
                              label=lab, **sty)
            ax[1, j].semilogx(check.omega, np.degrees(ph), label=lab, **sty)
        mt = check.metrics[name]
        ax[0, j].text(0.02, 0.03, f"fit {mt['fit_percent']:.1f} %, U {mt['theil']:.3f}",
                      transform=ax[0, j].transAxes, fontsize=8)
        if coh is not None:
            w, g = coh
            g = np.asarray(g)
            if g.ndim == 2 and g.shape[1] == len(outs):
                ax[2, j].semilogx(w, g[:, j], color="C2")
            ax[2, j].set_ylim(0.0, 1.05)
            ax[2, j].set_ylabel("coherence")
            ax[2, j].set_xlabel("frequency, rad/s")
            ax[2, j].grid(True, which="both", alpha=0.3)
    _label_bode_axes(ax[:2], outs, check.input_name, check.output_units, "rad")
    ax[0, 0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig, ax

