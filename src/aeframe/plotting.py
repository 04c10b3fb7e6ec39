"""Plots (matplotlib, imported lazily). Posterior plots that need arviz go through
:mod:`aeframe.inference`, the one module that imports arviz."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def _mpl():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg") and not _has_display():
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _has_display() -> bool:
    import os
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def bode(datasets: Sequence[Any], labels: Sequence[str] | None = None, outputs: Sequence[str] | None = None,
         input_index: int = 0, styles: Sequence[dict] | None = None, title: str | None = None,
         ax=None, unwrap: bool = True):
    """Bode magnitude (dB) and phase (deg) of several frequency-response data sets.

    Parameters
    ----------
    datasets
        :class:`~aeframe.data.FrequencyResponseData` objects.
    labels
        Legend entry per data set.
    outputs
        Output channels to show (default: those of the first data set); one column each.
    styles
        Matplotlib keyword arguments per data set.
    ax
        Existing ``(2, n_out)`` axes array to draw into.

    Returns
    -------
    (figure, axes)
    """
    plt = _mpl()
    outs = list(outputs or datasets[0].output_names)
    if ax is None:
        fig, ax = plt.subplots(2, len(outs), figsize=(4.2 * len(outs), 6.0), sharex=True,
                               squeeze=False)
    else:
        fig = np.ravel(ax)[0].figure
    labels = list(labels or [str(d.metadata.get("source", f"data {i}")) for i, d in enumerate(datasets)])
    styles = list(styles or [{} for _ in datasets])
    units_in = datasets[0].input_units[input_index] if datasets[0].input_units else ""
    for d, lab, sty in zip(datasets, labels, styles, strict=True):
        for j, o in enumerate(outs):
            if o not in d.output_names:
                continue
            k = d.output_names.index(o)
            h = d.response[:, k, input_index]
            ph = np.degrees(np.unwrap(np.angle(h)) if unwrap else np.angle(h))
            ax[0, j].semilogx(d.omega, 20 * np.log10(np.abs(h)), label=lab, **sty)
            ax[1, j].semilogx(d.omega, ph, label=lab, **sty)
    first = datasets[0]
    for j, o in enumerate(outs):
        unit = ""
        if o in first.output_names and first.output_units:
            unit = first.output_units[first.output_names.index(o)]
        ax[0, j].set_title(f"{o} / {first.input_names[input_index]}")
        ax[0, j].set_ylabel(f"magnitude, dB ({unit}/{units_in})" if unit else "magnitude, dB")
        ax[1, j].set_ylabel("phase, deg")
        ax[1, j].set_xlabel("frequency, rad/s")
        for a in ax[:, j]:
            a.grid(True, which="both", alpha=0.3)
    ax[0, 0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig, ax
