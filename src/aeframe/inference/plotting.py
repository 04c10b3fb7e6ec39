"""Plots (matplotlib, imported lazily). Posterior plots that need arviz go through
:mod:`aeframe.inference`, the one module that imports arviz."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..core import extensions


def _mpl():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg") and not _has_display():
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _has_display() -> bool:
    import os
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


#: how Bode plots draw the phase (see :func:`phase_deg`)
PHASE_MODES = ("wrap", "unwrap", "raw")


#: degrees below the low-frequency phase that a wrapped phase axis shows (the rest of 360° above)
PHASE_LAG_ROOM = 270.0


#: display symbols of channel and parameter names (mathtext)
SYMBOLS = {"alpha": r"$\alpha$", "q": r"$q$", "a_z": r"$a_z$", "delta": r"$\delta$",
           "theta": r"$\theta$", "u": r"$u$", "w": r"$w$"}


def symbol(name: str) -> str:
    r"""Display label of a channel or parameter name: ``"alpha"`` -> α, ``"Cm_q"`` ->
    :math:`C_{m_q}`, ``"omega_1"`` -> :math:`\omega_1` (matplotlib mathtext); unknown names are
    returned unchanged."""
    import re
    if name in SYMBOLS:
        return SYMBOLS[name]
    greek = {"alpha": r"\alpha", "delta": r"\delta", "eta": r"\eta", "etadot": r"\dot\eta",
             "q": "q", "zeta": r"\zeta", "omega": r"\omega"}
    m = re.fullmatch(r"C([zm])_(alpha|q|delta|eta|etadot)(?:_(\d+))?", name)
    if m:
        sub = greek[m.group(2)] + (f"_{m.group(3)}" if m.group(3) else "")
        return rf"$C_{{{m.group(1)}_{{{sub}}}}}$"
    m = re.fullmatch(r"(omega|zeta)_(\d+)", name)
    if m:
        return rf"${greek[m.group(1)]}_{{{m.group(2)}}}$"
    m = re.fullmatch(r"sigma_(\w+)", name)
    if m and m.group(1) in SYMBOLS:
        return rf"$\sigma_{{{SYMBOLS[m.group(1)].strip('$')}}}$"
    return name


def phase_deg(h: np.ndarray, mode: str = "wrap", center: float | None = None) -> np.ndarray:
    """Phase in degrees of a response ``h`` along its last (frequency) axis.

    ``"unwrap"``: continuous, starting from the principal value at the lowest frequency.
    ``"wrap"``: the unwrapped phase moved by whole turns into the 360° window
    ``[center - 270°, center + 90°)`` (``center`` default: the low-frequency value; the window
    leaves more room for lag than for lead, as poles and non-minimum-phase zeros lag), so a
    response with many elastic modes stays on one readable scale instead of drifting to -900°;
    :func:`break_wraps` interrupts the line at the wrap points. ``"raw"``: ``np.angle``.
    """
    if mode not in PHASE_MODES:
        from ..core.errors import InputError
        raise InputError(f"unknown phase mode {mode!r}", field="phase", fix=f"use one of {PHASE_MODES}")
    if mode == "raw":
        return np.degrees(np.angle(h))
    ph = np.degrees(np.unwrap(np.angle(h), axis=-1))
    if mode == "unwrap":
        return ph
    c = ph[..., :1] if center is None else center
    return ph - 360.0 * np.floor((ph - (c - PHASE_LAG_ROOM)) / 360.0)


def break_wraps(x: np.ndarray, y: np.ndarray, jump: float = 180.0) -> tuple[np.ndarray, np.ndarray]:
    """``x, y`` with a NaN inserted wherever ``y`` jumps by more than ``jump`` (a phase wrap), so
    matplotlib draws no vertical line there."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    idx = np.flatnonzero(np.abs(np.diff(y)) > jump) + 1
    if not idx.size:
        return x, y
    xm = np.sqrt(x[idx - 1] * x[idx]) if np.all(x > 0) else 0.5 * (x[idx - 1] + x[idx])
    return np.insert(x, idx, xm), np.insert(y, idx, np.nan)


def _break_at(x: np.ndarray, ref: np.ndarray, *ys: np.ndarray) -> tuple[np.ndarray, ...]:
    """``x, *ys`` with NaN rows inserted where the reference curve ``ref`` wraps."""
    idx = np.flatnonzero(np.abs(np.diff(ref)) > 180.0) + 1
    if not idx.size:
        return (np.asarray(x, dtype=float), *ys)
    xm = np.sqrt(x[idx - 1] * x[idx])
    return (np.insert(np.asarray(x, dtype=float), idx, xm),
            *(np.insert(np.asarray(y, dtype=float), idx, np.nan) for y in ys))


@extensions.provides("bode")
def bode(datasets: Sequence[Any], labels: Sequence[str] | None = None, outputs: Sequence[str] | None = None,
         input_index: int = 0, styles: Sequence[dict] | None = None, title: str | None = None,
         ax=None, unwrap: bool = True, phase: str | None = None):
    """Bode magnitude (dB) and phase (deg) of several frequency-response data sets.

    Parameters
    ----------
    datasets
        :class:`~aeframe.core.data.FrequencyResponseData` objects.
    labels
        Legend entry per data set.
    outputs
        Output channels to show (default: those of the first data set); one column each.
    styles
        Matplotlib keyword arguments per data set.
    ax
        Existing ``(2, n_out)`` axes array to draw into.
    unwrap
        ``False``: principal-value phase (the same as ``phase="raw"``).
    phase
        One of :data:`PHASE_MODES` (see :func:`phase_deg`); default ``"wrap"``: every curve in
        the 360° window centred on the first data set's low-frequency phase.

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
    mode = phase or ("wrap" if unwrap else "raw")
    centers: dict[str, float] = {}
    for d, lab, sty in zip(datasets, labels, styles, strict=True):
        for j, o in enumerate(outs):
            if o not in d.output_names:
                continue
            k = d.output_names.index(o)
            h = d.response[:, k, input_index]
            if o not in centers:        # one window per output: the first data set's start
                centers[o] = float(phase_deg(h[:1], "unwrap")[0])
            ph = phase_deg(h, mode, centers[o])
            ax[0, j].semilogx(d.omega, 20 * np.log10(np.abs(h)), label=lab, **sty)
            ax[1, j].semilogx(*break_wraps(d.omega, ph), label=lab, **sty)
    if mode == "wrap":
        for j, o in enumerate(outs):
            if o in centers:
                _phase_window(ax[1, j], centers[o])
    first = datasets[0]
    units = [first.output_units[first.output_names.index(o)]
             if o in first.output_names and first.output_units else "" for o in outs]
    _label_bode_axes(ax, outs, first.input_names[input_index], units, units_in)
    ax[0, 0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig, ax


def _phase_window(a, center: float) -> None:
    """y limits and 90° ticks of a wrapped phase axis: the 360° window of :func:`phase_deg`."""
    lo, hi = center - PHASE_LAG_ROOM, center + 360.0 - PHASE_LAG_ROOM
    a.set_ylim(lo - 8.0, hi + 8.0)
    a.set_yticks(90.0 * np.arange(np.ceil(lo / 90.0), np.floor(hi / 90.0) + 1))


def _label_bode_axes(ax, outs: Sequence[str], input_name: str, units: Sequence[str] | None = None,
                     input_unit: str = "") -> None:
    """Titles, axis labels and grids of a ``(2, n_out)`` Bode axes array, one column per output."""
    for j, o in enumerate(outs):
        unit = units[j] if units else ""
        ax[0, j].set_title(f"{symbol(o)} / {symbol(input_name)}")
        ax[0, j].set_ylabel(f"magnitude, dB ({unit}/{input_unit})" if unit else "magnitude, dB")
        ax[1, j].set_ylabel("phase, deg")
        ax[1, j].set_xlabel("frequency, rad/s")
        for a in ax[:, j]:
            a.grid(True, which="both", alpha=0.3)


_EST_COLORS = {"mcmc": "C0", "fd-mle": "C1", "ekf": "C2", "ukf": "C3"}


def _idata(obj: Any):
    from . import adapter as inference
    return inference.as_inference_data(obj)


def _label(idata, default: str = "") -> str:
    from . import adapter as inference
    at = inference.get_attrs(idata)
    parts = [str(at[k]) for k in ("model", "estimator", "aircraft") if at.get(k)]
    return " / ".join(parts) or default


def _entries(objs: Any, labels: Sequence[str] | None = None) -> list[tuple[str, Any]]:
    """``[(label, idata)]`` from a mapping, a sequence or a single object."""
    from collections.abc import Mapping

    from ..core.errors import InputError
    if isinstance(objs, Mapping):
        items = [(str(k), _idata(v)) for k, v in objs.items()]
    else:
        seq = list(objs) if isinstance(objs, list | tuple) else [objs]
        items = [(_label(i, f"result {k + 1}"), i) for k, i in enumerate(_idata(v) for v in seq)]
    if labels is not None:
        labels = list(labels)
        if len(labels) != len(items):
            raise InputError(f"{len(labels)} labels for {len(items)} results", field="labels",
                             fix="give one label per result")
        items = [(lab, i) for lab, (_, i) in zip(labels, items, strict=True)]
    if not items:
        raise InputError("nothing to plot", field="results", fix="pass at least one result")
    return items


def _names(idata, var_names: Sequence[str] | None) -> list[str]:
    from ..core.errors import ParameterError
    from . import adapter as inference
    names = inference.parameter_names(idata)
    if var_names is None:
        return names
    missing = [n for n in var_names if n not in names]
    if missing:
        raise ParameterError(f"unknown parameter(s) {missing}", field="var_names",
                             fix=f"use some of {names}")
    return list(var_names)


def _reference(idata, which: str, given: Any) -> dict[str, float]:
    """True values / Eq. (4) prediction: ``True`` -> from the attrs, a mapping -> as given."""
    from . import adapter as inference
    if given is None or given is False:
        return {}
    if given is True:
        v = inference.get_attrs(idata).get(which)
        return {str(k): float(x) for k, x in v.items()} if isinstance(v, dict) else {}
    return {str(k): float(x) for k, x in dict(given).items()}


def plot_trace(result: Any, var_names: Sequence[str] | None = None, true_values: Any = True,
               max_chains: int = 16, bins: int = 40):
    """Trace (value against step for each chain/walker) and marginal histogram per parameter.

    Parameters
    ----------
    result
        :class:`~aeframe.core.result.EstimationResult`, InferenceData or ``.nc`` path.
    var_names
        Parameters to show (default: all estimated).
    true_values
        ``True`` (from the attrs, when the data were simulated), a mapping, or ``None``.
    max_chains
        At most this many chains drawn in the trace (evenly spaced); all enter the histogram.

    Returns
    -------
    (figure, axes) with axes of shape ``(n_par, 2)``.
    """
    from . import adapter as inference
    plt = _mpl()
    idata = _idata(result)
    names = _names(idata, var_names)
    draws = inference.posterior_draws(idata, names)
    at = inference.get_attrs(idata)
    truth = _reference(idata, "true_values", true_values)
    fig, ax = plt.subplots(len(names), 2, figsize=(10, 1.9 * len(names) + 0.6), squeeze=False,
                           gridspec_kw={"width_ratios": [3, 1]})
    for r, n in enumerate(names):
        x = draws[n]
        steps = int(at.get("burn_in", 0)) + int(at.get("thin", 1)) * np.arange(x.shape[1])
        pick = np.unique(np.linspace(0, x.shape[0] - 1, min(max_chains, x.shape[0])).astype(int))
        for c in pick:
            ax[r, 0].plot(steps, x[c], lw=0.6, alpha=0.6)
        ax[r, 1].hist(x.ravel(), bins=bins, density=True, color="0.55", orientation="horizontal")
        if n in truth:
            for a in ax[r]:
                a.axhline(truth[n], color="k", lw=1.2, ls="-", label="true")
        ax[r, 0].set_ylabel(symbol(n))
        ax[r, 1].set_yticklabels([])
        ax[r, 1].sharey(ax[r, 0])
    ax[-1, 0].set_xlabel("step" if at.get("posterior_kind") == "mcmc" else "draw")
    ax[-1, 1].set_xlabel("density")
    fig.suptitle(f"trace: {_label(idata)}")
    fig.tight_layout()
    return fig, ax


def plot_rank(result: Any, var_names: Sequence[str] | None = None, bins: int | None = None,
              max_chains: int = 8):
    """Rank plots: histograms of the pooled ranks of each chain's draws. Well-mixed chains give
    flat histograms (dashed line: the uniform expectation with its ~95 % band). ``bins`` defaults
    to about eight draws per bin and chain; at most ``max_chains`` chains are shown."""
    from scipy.stats import rankdata

    from . import adapter as inference
    plt = _mpl()
    idata = _idata(result)
    names = _names(idata, var_names)
    draws = inference.posterior_draws(idata, names)
    fig, ax = plt.subplots(1, len(names), figsize=(2.6 * len(names) + 0.6, 3.6), squeeze=False)
    ax = ax[0]
    for a, n in zip(ax, names, strict=True):
        x = draws[n]
        n_ch, n_dr = x.shape
        nb = bins or int(np.clip(n_dr // 8, 4, 20))      # about 8 draws per bin and chain
        ranks = rankdata(x.ravel()).reshape(x.shape)
        edges = np.linspace(0.5, x.size + 0.5, nb + 1)
        pick = np.unique(np.linspace(0, n_ch - 1, min(max_chains, n_ch)).astype(int))
        expected = n_dr / nb
        band = 1.96 * np.sqrt(expected * (1 - 1 / nb))
        for off, c in enumerate(pick):
            h, _ = np.histogram(ranks[c], edges)
            base = off * 2.5 * expected
            a.stairs(base + h, edges, baseline=base, fill=True, alpha=0.7)
            a.hlines([base + expected], edges[0], edges[-1], colors="k", linestyles="--", lw=0.7)
            a.fill_between([edges[0], edges[-1]], base + expected - band, base + expected + band,
                           color="k", alpha=0.08, lw=0)
        a.set_title(symbol(n))
        a.set_yticks([])
        a.set_xlabel("rank (all chains)")
    ax[0].set_ylabel(f"chains ({len(pick)} of {draws[names[0]].shape[0]})")
    fig.suptitle(f"rank plot: {_label(idata)}")
    fig.tight_layout()
    return fig, ax


def plot_pair(result: Any, var_names: Sequence[str] | None = None, true_values: Any = True,
              max_points: int = 2000, bins: int = 30, seed: int = 0):
    """Corner plot: marginal histograms on the diagonal, pairwise scatter below, true values marked.

    Returns
    -------
    (figure, axes) with axes of shape ``(n_par, n_par)`` (upper triangle hidden).
    """
    from . import adapter as inference
    plt = _mpl()
    idata = _idata(result)
    names = _names(idata, var_names)
    d = inference.posterior_draws(idata, names)
    X = np.column_stack([d[n].ravel() for n in names])
    if X.shape[0] > max_points:
        X_sc = X[np.random.default_rng(seed).choice(X.shape[0], max_points, replace=False)]
    else:
        X_sc = X
    truth = _reference(idata, "true_values", true_values)
    k = len(names)
    fig, ax = plt.subplots(k, k, figsize=(1.9 * k + 1, 1.9 * k + 1), squeeze=False)
    for i in range(k):
        for j in range(k):
            a = ax[i, j]
            if j > i:
                a.set_visible(False)
                continue
            if i == j:
                a.hist(X[:, i], bins=bins, density=True, color="0.55")
                a.set_yticks([])
                if names[i] in truth:
                    a.axvline(truth[names[i]], color="k", lw=1.2)
            else:
                a.scatter(X_sc[:, j], X_sc[:, i], s=2, alpha=0.3, color="C0", rasterized=True)
                if names[j] in truth:
                    a.axvline(truth[names[j]], color="k", lw=0.8)
                if names[i] in truth:
                    a.axhline(truth[names[i]], color="k", lw=0.8)
                if names[i] in truth and names[j] in truth:
                    a.plot(truth[names[j]], truth[names[i]], "k*", ms=8, label="true")
            if i == k - 1:
                a.set_xlabel(symbol(names[j]))
            else:
                a.set_xticklabels([])
            if j == 0 and i > 0:
                a.set_ylabel(symbol(names[i]))
            elif i != j:
                a.set_yticklabels([])
    fig.suptitle(f"posterior pairs: {_label(idata)}" + ("  (black: true values)" if truth else ""))
    fig.tight_layout()
    return fig, ax


def forest_rows(results: Any, var_names: Sequence[str] | None = None, hdi_prob: float = 0.94,
                labels: Sequence[str] | None = None, true_values: Any = True,
                eq4_prediction: Any = True) -> list[dict[str, Any]]:
    """The numbers a forest plot shows, one dict per (result, parameter): ``label``,
    ``parameter``, ``mean``, ``sd``, ``hdi`` (``hdi_prob``), ``iqr`` (central 50 %), ``true``,
    ``eq4``, ``z`` ((mean - true) / sd), ``estimator``, ``kind``, ``aircraft``."""
    from . import adapter as inference
    rows = []
    for lab, idata in _entries(results, labels):
        at = inference.get_attrs(idata)
        names = _names(idata, None)
        if var_names is not None:
            names = [n for n in var_names if n in names]
        d = inference.posterior_draws(idata, names)
        truth = _reference(idata, "true_values", true_values)
        eq4 = _reference(idata, "eq4_prediction", eq4_prediction)
        for n in names:
            x = d[n].ravel()
            m, s = float(x.mean()), float(x.std(ddof=1))
            t = truth.get(n)
            rows.append({"label": lab, "parameter": n, "mean": m, "sd": s,
                         "hdi": inference.sample_hdi(x, hdi_prob),
                         "iqr": tuple(float(q) for q in np.quantile(x, [0.25, 0.75])),
                         "true": t, "eq4": eq4.get(n),
                         "z": (m - t) / s if t is not None and s > 0 else None,
                         "estimator": str(at.get("estimator", "")),
                         "kind": str(at.get("posterior_kind", "")),
                         "aircraft": str(at.get("aircraft", ""))})
    return rows


def plot_forest(results: Any, var_names: Sequence[str] | None = None, hdi_prob: float = 0.94,
                labels: Sequence[str] | None = None, true_values: Any = True,
                eq4_prediction: Any = True, show_z: bool = True, ncols: int | None = None,
                title: str | None = None):
    """Forest plot comparing models and estimators per parameter: the key figure.

    One panel per parameter, one row per result (top to bottom in the order given): the posterior
    mean (circle: samples; square: Gaussian/Laplace approximation), the central 50 % interval
    (thick) and the ``hdi_prob`` HDI (thin), coloured by estimator. The true value is a solid black
    line and the note's Eq. (4) prediction (the rigid derivatives with every mode folded in
    quasi-statically, i.e. what a rigid model is expected to estimate) a dashed red line over the
    rows of each aircraft. With ``show_z`` each row is annotated with ``|error| / sd``: a rigid
    model on a flexible aircraft shows a narrow interval far from the truth (large ``z``), the full
    model a wider interval around it.

    Parameters
    ----------
    results
        ``{label: result | InferenceData | path}`` or a sequence of them (labels from the attrs:
        model / estimator / aircraft).
    var_names
        Parameters (default: those of the first result).
    true_values, eq4_prediction
        ``True`` (from each result's attrs), a mapping applied to every row, or ``None``.

    Returns
    -------
    (figure, axes)
    """
    plt = _mpl()
    rows = forest_rows(results, var_names, hdi_prob, labels, true_values, eq4_prediction)
    entry_labels = list(dict.fromkeys(r["label"] for r in rows))
    params = list(dict.fromkeys(r["parameter"] for r in rows))
    if var_names is not None:
        unknown = [p for p in var_names if p not in params]
        params = [p for p in var_names if p in params]
        if not params:       # nothing to draw: say which names exist instead of dividing by 0
            from ..core.errors import ParameterError
            known = sorted({r["parameter"] for r in forest_rows(results, None, hdi_prob, labels,
                                                                  None, None)})
            raise ParameterError(f"no result has parameter(s) {unknown}", field="var_names",
                                 fix=f"choose among {known}")
    n_e = len(entry_labels)
    ncols = ncols or min(3, len(params))
    nrows = int(np.ceil(len(params) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.6 * ncols + 2.2, 0.32 * n_e * nrows + 1.6),
                             squeeze=False, sharey=True)
    ypos = {lab: n_e - 1 - i for i, lab in enumerate(entry_labels)}
    handles: dict[str, Any] = {}
    for pi, par in enumerate(params):
        a = axes[pi // ncols, pi % ncols]
        prow = [r for r in rows if r["parameter"] == par]
        for r in prow:
            y = ypos[r["label"]]
            col = _EST_COLORS.get(r["estimator"], "C4")
            a.plot(r["hdi"], [y, y], color=col, lw=1.2)
            a.plot(r["iqr"], [y, y], color=col, lw=3.5)
            mk = "o" if r["kind"] == "mcmc" else "s"
            h, = a.plot(r["mean"], y, mk, color=col, ms=5, mec="k", mew=0.5)
            handles.setdefault(f"{r['estimator']} ({'samples' if mk == 'o' else 'Gaussian approx.'})", h)
            if show_z and r["z"] is not None:
                a.annotate(f"{abs(r['z']):.1f}", (1.0, y), xycoords=("axes fraction", "data"),
                           xytext=(2, 0), textcoords="offset points", va="center", fontsize=6.5,
                           color="C3" if abs(r["z"]) > 3 else "0.3")
        trues = {r["true"] for r in prow if r["true"] is not None}
        if len(trues) == 1:
            handles.setdefault("true value", a.axvline(trues.pop(), color="k", lw=1.2))
        else:
            for r in prow:
                if r["true"] is not None:
                    y = ypos[r["label"]]
                    handles.setdefault("true value", a.plot([r["true"]] * 2, [y - .4, y + .4],
                                                            color="k", lw=1.2)[0])
        by_ac: dict[tuple[str, float], list[float]] = {}
        for r in prow:
            if r["eq4"] is not None:
                by_ac.setdefault((r["aircraft"], r["eq4"]), []).append(ypos[r["label"]])
        for (ac, v), ys in by_ac.items():
            h = a.vlines(v, min(ys) - 0.45, max(ys) + 0.45, colors="C3", linestyles="--", lw=1.1)
            handles.setdefault("Eq. (4) prediction", h)
            a.annotate(ac, (v, max(ys) + 0.45), fontsize=6, color="C3", ha="center", va="bottom")
        a.set_title(symbol(par), fontsize=9)
        a.grid(True, axis="x", alpha=0.3)
        a.tick_params(labelsize=7)
    for k in range(len(params), nrows * ncols):
        axes[k // ncols, k % ncols].set_visible(False)
    for a in axes[:, 0]:
        a.set_yticks([ypos[lab] for lab in entry_labels])
        a.set_yticklabels(entry_labels, fontsize=7)
        a.set_ylim(-0.8, n_e - 0.2 + 0.5)
    fig.legend(list(handles.values()), list(handles.keys()), loc="lower center",
               ncol=min(4, len(handles)), fontsize=7, frameon=False)
    fig.suptitle(title or f"posterior mean, 50 % interval and {100 * hdi_prob:.0f} % HDI per "
                          "parameter" + ("  (numbers: |error| / sd)" if show_z else ""), fontsize=9)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return fig, axes


def plot_ppc(results: Any, outputs: Sequence[str] | None = None, prob: float = 0.94,
             kind: str = "model", labels: Sequence[str] | None = None, max_draws: int = 500,
             input_index: int = 0, seed: int = 0):
    """Posterior-predictive Bode bands over the data.

    For each result, the central ``prob`` band and the median of the magnitude (dB) and phase (deg)
    of ``kind="model"`` (the noise-free model response: where the true response lies) or
    ``kind="replicate"`` (replicated data: where the data should scatter), drawn over the observed
    data of the first result (dots). A misspecified model shows a narrow band that misses the data
    near the elastic modes.

    Returns
    -------
    (figure, axes) with axes of shape ``(2, n_out)``.
    """
    from ..core.errors import InputError
    from . import adapter as inference
    plt = _mpl()
    items = _entries(results, labels)
    obs = inference.observed_data(items[0][1])
    if obs is None:
        raise InputError(f"{items[0][0]} has no observed data", field="observed_data",
                         fix="for a point estimator, use to_inference_data(model=..., data=...)")
    outs = list(outputs or obs.output_names)
    bad = [o for o in outs if o not in obs.output_names]
    if bad:
        raise InputError(f"unknown output(s) {bad}", field="outputs", fix=f"use {obs.output_names}")
    fig, ax = plt.subplots(2, len(outs), figsize=(4.2 * len(outs), 6.0), sharex=True, squeeze=False)
    lo_q, hi_q = (1 - prob) / 2, (1 + prob) / 2
    rng = np.random.default_rng(seed)
    centers: dict[str, float] = {}          # per output: the first result's low-frequency phase
    ref_phase: dict[str, np.ndarray] = {}    # per output: the first result's displayed phase
    for ci, (lab, idata) in enumerate(items):
        pred = inference.predictive(idata, kind)
        if pred is None:
            raise InputError(f"{lab} has no posterior-predictive '{kind}' responses",
                             field="posterior_predictive",
                             fix="fit with mcmc(predictive=True), or convert a point estimate with "
                                 "to_inference_data(model=..., data=...)")
        own = inference.observed_data(idata)
        if own is None:
            raise InputError(f"{lab} has no observed data", field="observed_data",
                             fix="for a point estimator, use to_inference_data(model=..., data=...)")
        o_names, w = own.output_names, own.omega
        P = pred.reshape((-1,) + pred.shape[2:])
        if P.shape[0] > max_draws:
            P = P[rng.choice(P.shape[0], max_draws, replace=False)]
        col = f"C{ci}"
        for j, o in enumerate(outs):
            if o not in o_names:
                continue
            h = P[:, :, o_names.index(o), input_index]
            mag = 20 * np.log10(np.abs(h))
            # The draws' phases are compared point by point with the circular mean of the draws
            # (never unwrapped one by one: a draw that unwraps differently near a lightly damped
            # mode would add a 360° band that is no uncertainty at all); the reference itself is
            # shown wrapped into the window of the first result's low-frequency value.
            mean_dir = np.mean(h / np.where(np.abs(h) > 0, np.abs(h), 1.0), axis=0)
            centers.setdefault(o, float(phase_deg(mean_dir, "unwrap")[0]))
            ref = phase_deg(mean_dir, "wrap", centers[o])
            ref_phase.setdefault(o, ref)
            ph = ref + (np.degrees(np.angle(h)) - ref + 180.0) % 360.0 - 180.0
            qlo, med, qhi = np.quantile(mag, [lo_q, 0.5, hi_q], axis=0)
            ax[0, j].fill_between(w, qlo, qhi, color=col, alpha=0.3, lw=0)
            ax[0, j].semilogx(w, med, color=col, lw=1.0, label=f"{lab}")
            qlo, med, qhi = np.quantile(ph, [lo_q, 0.5, hi_q], axis=0)
            wb, qlo, med, qhi = _break_at(w, ref, qlo, med, qhi)
            ax[1, j].fill_between(wb, qlo, qhi, color=col, alpha=0.3, lw=0)
            ax[1, j].semilogx(wb, med, color=col, lw=1.0, label=f"{lab}")
    for j, o in enumerate(outs):
        k = obs.output_names.index(o)
        z = obs.response[:, k, input_index]
        ph = np.degrees(np.angle(z))
        if o in ref_phase:
            ph = ref_phase[o] + (ph - ref_phase[o] + 180.0) % 360.0 - 180.0
            _phase_window(ax[1, j], centers[o])
        ax[0, j].semilogx(obs.omega, 20 * np.log10(np.abs(z)), "k.", ms=2.5, label="data")
        ax[1, j].semilogx(obs.omega, ph, "k.", ms=2.5, label="data")
    _label_bode_axes(ax, outs, obs.input_names[input_index])
    ax[0, 0].legend(fontsize=7)
    fig.suptitle(f"posterior predictive ({'model response' if kind == 'model' else 'replicated data'}"
                 f", {100 * prob:.0f} % band) over the data")
    fig.tight_layout()
    return fig, ax

