"""Figures of a Kalman-filter result (``ekf``/``ukf``): parameter histories with their ±2σ
bands, innovations with their predicted ±2σ bands.

They read only ``result.info`` (``t``, ``theta_history``, ``theta_std_history``, the smoothed
histories, ``innovations``, ``innovation_std``, ``output_names``, ``true_values``), so they live
here, beside the other result figures, rather than in the filter plugin; the plugin
(``aeframe_plugins.kalman``) re-exports them under the same names.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.errors import InputError
from ..core.result import EstimationResult
from .plotting import _mpl

__all__ = ["plot_history", "plot_innovations"]


def plot_history(result: EstimationResult, true_values: dict[str, float] | None = None,
                 names: list[str] | None = None, smoothed: bool = False, ax=None,
                 reference_label: str = "true"):
    """Parameter histories of a Kalman-filter result with their ±2σ bands.

    Parameters
    ----------
    result
        From ``ekf``/``ukf``.
    true_values
        Optional reference values drawn as dashed lines (default ``info["true_values"]``).
    names
        Parameters to show (default all).
    smoothed
        Show the RTS-smoothed histories (needs ``smoother=True``).
    ax
        Existing axes array with one entry per parameter.
    reference_label
        Legend entry of the ``true_values`` lines (e.g. another estimator's result).

    Returns
    -------
    (figure, axes)
    """
    plt = _mpl()
    info = result.info
    key = "smoothed_theta" if smoothed else "theta"
    if f"{key}_history" not in info:
        raise InputError("the result carries no such history", field="smoothed",
                         fix="fit with smoother=True" if smoothed else "use an ekf/ukf result")
    names = list(names or result.parameter_names)
    idx = [result.parameter_names.index(n) for n in names]
    t = np.asarray(info["t"])
    th = np.asarray(info[f"{key}_history"])[:, idx]
    sd = np.asarray(info[f"{key}_std_history"])[:, idx]
    truth = true_values if true_values is not None else info.get("true_values", {})
    if ax is None:
        ncol = 2 if len(names) > 1 else 1
        nrow = math.ceil(len(names) / ncol)
        fig, ax = plt.subplots(nrow, ncol, figsize=(5.0 * ncol, 2.2 * nrow), sharex=True,
                               squeeze=False)
    else:
        fig = np.ravel(ax)[0].figure
    axes = np.ravel(ax)
    for a, j, n in zip(axes, range(len(names)), names, strict=False):
        a.fill_between(t, th[:, j] - 2 * sd[:, j], th[:, j] + 2 * sd[:, j], alpha=0.25,
                       label="±2σ")
        a.plot(t, th[:, j], lw=1.2, label=result.estimator_name)
        if truth and n in truth:
            a.axhline(truth[n], color="k", ls="--", lw=1, label=reference_label)
        a.set_ylabel(n)
        a.grid(True, alpha=0.3)
        lo, hi = np.percentile(th[:, j], [2, 98])
        span = max(hi - lo, 4 * sd[-1, j], 1e-12)
        a.set_ylim(lo - 0.5 * span, hi + 0.5 * span)
    for a in axes[len(names):]:
        a.set_visible(False)
    for a in axes[max(0, len(names) - 2):len(names)]:
        a.set_xlabel("time, s")
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{result.estimator_name} on {result.model_name}: parameter histories")
    fig.tight_layout()
    return fig, ax


def plot_innovations(result: EstimationResult, ax=None):
    """Innovations of every measured output with their ±2σ predicted bands."""
    plt = _mpl()
    info = result.info
    t, nu, sd = (np.asarray(info[k]) for k in ("t", "innovations", "innovation_std"))
    outs = info["output_names"]
    if ax is None:
        fig, ax = plt.subplots(len(outs), 1, figsize=(7, 1.8 * len(outs)), sharex=True,
                               squeeze=False)
    else:
        fig = np.ravel(ax)[0].figure
    for a, j, o in zip(np.ravel(ax), range(len(outs)), outs, strict=True):
        a.fill_between(t, -2 * sd[:, j], 2 * sd[:, j], alpha=0.25, color="C1", label="±2σ")
        a.plot(t, nu[:, j], lw=0.6, label="innovation")
        a.set_ylabel(o)
        a.grid(True, alpha=0.3)
    np.ravel(ax)[-1].set_xlabel("time, s")
    np.ravel(ax)[0].legend(fontsize=7)
    fig.tight_layout()
    return fig, ax
