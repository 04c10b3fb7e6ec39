"""Fit metrics and model-vs-measurement checks: the flight-test engineer's validation.

Metrics per channel (:func:`fit_metrics`), for measured ``y`` and model ``ŷ`` with residual
``e = y - ŷ`` over the samples (or frequencies) of one channel:

* residual RMS, ``sqrt(mean |e|^2)`` in the channel's unit;
* fit %, ``100 (1 - ||e|| / ||y - ȳ||)`` (100 % a perfect match, 0 % no better than the mean,
  negative worse than the mean; the "fit" figure of MATLAB's ``compare``);
* Theil's inequality coefficient ``U = RMS(e) / (RMS(y) + RMS(ŷ))`` (0 perfect, 1 no skill;
  below about 0.25-0.3 is the usual acceptance level of a flight-simulation match).

The same definitions apply to complex frequency responses (``|.|`` the modulus, ``ȳ`` the
complex mean over the frequencies).

Time-domain checks (:func:`simulate_record`) run a model on a record's measured input, exactly
discretized (the one simulator, :func:`aeframe.lti.simulator.simulate_held`), with the nuisance quantities an
engineer allows on a validation record and nothing else: the initial state ``x0`` and a constant
bias per output. The model's outputs are linear in both, ``ŷ_k = y_forced,k + C Φ^k x0 + b``, so
they are found by one weighted linear least-squares solve with every model parameter held at
its estimate (each channel weighted by the inverse standard deviation of its measurement, so
that channels in rad, rad/s and g count alike). A constant offset of the recorded input (a trim
not quite removed) is absorbed exactly by the pair: a steady initial state plus an output bias.

Residual whiteness (:func:`residual_autocorrelation`): the normalized sample autocorrelation
with the large-sample 95 % band ``±1.96/sqrt(N)`` of a white sequence.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.data import TimeSeriesData
from ..core.errors import DataError, InputError
from ..core.nonlinear import NonlinearModel, absolute_record, is_nonlinear
from ..core.sampling import sampled_response_options
from ..lti.simulator import simulate_held

#: names and meaning of the per-channel metrics, in report order
METRICS: dict[str, str] = {
    "rms": "residual RMS (channel unit)",
    "fit_percent": "fit %, 100 (1 - ||e|| / ||y - mean(y)||)",
    "theil": "Theil inequality coefficient RMS(e) / (RMS(y) + RMS(y_model))",
}


def _columns(a: Any, what: str) -> np.ndarray:
    arr = np.asarray(a)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] < 2:
        raise InputError(f"{what} must be (samples, channels) with at least 2 samples, got shape "
                         f"{arr.shape}", field=what, fix="pass one column per channel")
    return arr


def residual_rms(residuals: Any) -> np.ndarray:
    """``sqrt(mean |e|^2)`` per column of ``residuals`` ``(N,)`` or ``(N, channels)``."""
    e = _columns(residuals, "residuals")
    return np.sqrt(np.mean(np.abs(e) ** 2, axis=0))


def fit_percent(measured: Any, predicted: Any) -> np.ndarray:
    """``100 (1 - ||y - ŷ|| / ||y - ȳ||)`` per column (``nan`` for a constant measurement)."""
    y, yh = _columns(measured, "measured"), _columns(predicted, "predicted")
    _same_shape(y, yh)
    num = np.linalg.norm(y - yh, axis=0)
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, 100.0 * (1.0 - num / np.where(den > 0, den, 1.0)), np.nan)


def theil_inequality(measured: Any, predicted: Any) -> np.ndarray:
    """Theil's ``U = RMS(y - ŷ) / (RMS(y) + RMS(ŷ))`` per column (0 perfect, 1 no skill)."""
    y, yh = _columns(measured, "measured"), _columns(predicted, "predicted")
    _same_shape(y, yh)
    den = residual_rms(y) + residual_rms(yh)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, residual_rms(y - yh) / np.where(den > 0, den, 1.0), np.nan)


def _same_shape(a: np.ndarray, b: np.ndarray) -> None:
    if a.shape != b.shape:
        raise InputError(f"measured {a.shape} and predicted {b.shape} differ in shape",
                         field="predicted", fix="compare the same channels over the same samples")


def fit_metrics(measured: Any, predicted: Any, names: Sequence[str] | None = None
                ) -> dict[str, dict[str, float]]:
    """Every metric of :data:`METRICS` per channel: ``{channel: {metric: value}}``.

    Parameters
    ----------
    measured, predicted
        ``(N, channels)`` (or ``(N,)``) real time histories or complex frequency responses.
    names
        Channel names (default ``"0", "1", ...``).
    """
    y, yh = _columns(measured, "measured"), _columns(predicted, "predicted")
    _same_shape(y, yh)
    names = [str(i) for i in range(y.shape[1])] if names is None else list(names)
    if len(names) != y.shape[1]:
        raise InputError(f"{len(names)} names for {y.shape[1]} channels", field="names",
                         fix="name every channel")
    cols = {"rms": residual_rms(y - yh), "fit_percent": fit_percent(y, yh),
            "theil": theil_inequality(y, yh)}
    return {n: {m: float(cols[m][j]) for m in METRICS} for j, n in enumerate(names)}


def residual_autocorrelation(residuals: Any, max_lag: int | None = None
                             ) -> tuple[np.ndarray, np.ndarray, float]:
    """Normalized sample autocorrelation of each residual channel and its 95 % whiteness band.

    ``r(k) = sum_i (e_i - ē)(e_{i+k} - ē) / sum_i (e_i - ē)^2`` (the biased estimate, so
    ``r(0) = 1`` and ``|r(k)| <= 1``), computed for all lags at once by FFT.

    Parameters
    ----------
    residuals
        ``(N,)`` or ``(N, channels)``, real.
    max_lag
        Largest lag (default ``min(N - 1, max(20, N // 4))``).

    Returns
    -------
    lags : numpy.ndarray
        ``0 .. max_lag``.
    acf : numpy.ndarray
        ``(max_lag + 1, channels)``.
    band : float
        ``1.96 / sqrt(N)``: a white sequence's ``r(k)``, ``k >= 1``, lies inside ``±band`` with
        about 95 % probability.
    """
    e = np.asarray(_columns(residuals, "residuals"), dtype=float)
    n = e.shape[0]
    if max_lag is None:
        max_lag = min(n - 1, max(20, n // 4))
    if not 0 <= int(max_lag) < n:
        raise InputError(f"max_lag {max_lag} outside 0..{n - 1}", field="max_lag",
                         fix="choose a lag shorter than the record")
    max_lag = int(max_lag)
    d = e - e.mean(axis=0)
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    f = np.fft.rfft(d, nfft, axis=0)
    c = np.fft.irfft(np.abs(f) ** 2, nfft, axis=0)[: max_lag + 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        acf = np.where(c[:1] > 0, c / np.where(c[:1] > 0, c[:1], 1.0), 0.0)
    return np.arange(max_lag + 1), acf, 1.96 / np.sqrt(n)


# ---------------------------------------------------------------------------------------------
# model vs record
# ---------------------------------------------------------------------------------------------
@dataclass
class RecordCheck:
    """A model run on a record's measured input, against the measured outputs.

    Attributes
    ----------
    t, inputs, measured, predicted
        Time ``(N,)``, inputs ``(N, m)``, measured and model outputs ``(N, p)``.
    input_names, output_names, output_units
        Channel names and units.
    x0, bias
        The initial state and output biases estimated on this record (zeros when not estimated).
    state_names
        Names of ``x0``'s entries.
    metrics
        :func:`fit_metrics` per output channel.
    settings
        How the check was made (hold, nuisance quantities).
    """

    t: np.ndarray
    inputs: np.ndarray
    measured: np.ndarray
    predicted: np.ndarray
    input_names: list[str]
    output_names: list[str]
    output_units: list[str]
    x0: np.ndarray
    bias: np.ndarray
    state_names: list[str]
    metrics: dict[str, dict[str, float]]
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def residuals(self) -> np.ndarray:
        return self.measured - self.predicted

    def autocorrelation(self, max_lag: int | None = None) -> tuple[np.ndarray, np.ndarray, float]:
        """:func:`residual_autocorrelation` of the residuals."""
        return residual_autocorrelation(self.residuals, max_lag)


def _record_channels(data: Any, names: Sequence[str], kind: str) -> np.ndarray:
    have = data.input_names if kind == "input" else data.output_names
    arr = data.inputs if kind == "input" else data.outputs
    missing = [n for n in names if n not in have]
    if missing:
        raise DataError(f"the record has no {kind} channel(s) {missing} the model needs (it has "
                        f"{list(have)})", source=str(data.metadata.get("source", "record")),
                        field=f"{kind}_names", fix=f"map {missing} in the channel map")
    return arr[:, [list(have).index(n) for n in names]]


def simulate_record(model: Any, data: Any, theta: Any = None, *, initial_state: str = "estimate",
                    biases: bool = True, hold: str | None = None) -> RecordCheck:
    """Run ``model`` on ``data``'s measured input and compare with the measured outputs.

    Parameters
    ----------
    model
        Any :class:`~aeframe.core.model.Model`.
    data
        :class:`~aeframe.core.data.TimeSeriesData` (trims removed or not: see ``biases``).
    theta
        Free-parameter values (default: the model's current values).
    initial_state
        ``"estimate"`` (least squares on this record, the default) or ``"zero"`` (trim).
    biases
        Estimate a constant bias per output channel (default True).
    hold
        Input reconstruction between samples: ``"zoh-mid"`` or ``"zoh"``; default the record's
        ``metadata["input_hold"]`` when it is one of those, else ``"zoh-mid"`` (the midpoint rule,
        the better choice for measured, smooth inputs).

    Returns
    -------
    RecordCheck
        Only the output channels the model and the record share are compared.
    """
    if initial_state not in ("estimate", "zero"):
        raise InputError(f"unknown initial_state {initial_state!r}", field="initial_state",
                         fix="use 'estimate' or 'zero'")
    if is_nonlinear(model):
        return _simulate_nonlinear(model, data, theta, initial_state, biases, hold)
    ss = model.statespace(theta)
    outs = [o for o in ss.output_names if o in data.output_names]
    if not outs:
        raise DataError(f"the record's outputs {data.output_names} share none with the model's "
                        f"{list(ss.output_names)}", source=str(data.metadata.get("source", "record")),
                        field="output_names", fix="map alpha, q and/or a_z in the channel map")
    rows = [list(ss.output_names).index(o) for o in outs]
    C, D = np.asarray(ss.C, float)[rows], np.asarray(ss.D, float)[rows]
    if hasattr(data, "with_model_inputs"):
        # measured-variable inputs (V, theta), constant inputs of offsets and biases, and the
        # dynamic-pressure products come from the record as the estimators take them
        data = data.with_model_inputs(list(ss.input_names),
                                      list(getattr(model, "constant_inputs", []) or []))
    u = _record_channels(data, list(ss.input_names), "input")
    y = _record_channels(data, outs, "output")
    if hold is None:
        hold = str(data.metadata.get("input_hold", "zoh-mid"))
        hold = hold if hold in ("zoh", "zoh-mid") else "zoh-mid"
    # the forced response and the free responses C Phi^k (the initial state enters linearly)
    # from the one simulator
    sim = simulate_held(np.asarray(ss.A, float), np.asarray(ss.B, float), C, D, u, data.dt,
                        hold=hold, x0_sensitivity=True)
    n_x, N = ss.A.shape[0], u.shape[0]
    y_forced = sim.y[0]                                         # (N, p)
    assert sim.dy_dx0 is not None                               # x0_sensitivity=True
    free = sim.dy_dx0[0]                                        # (N, p, n_x): C Phi^k
    p = len(outs)
    blocks = []
    if initial_state == "estimate":
        blocks.append(free)
    if biases:
        blocks.append(np.broadcast_to(np.eye(p), (N, p, p)))
    x0, b = np.zeros(n_x), np.zeros(p)
    y_model = y_forced
    if blocks:
        R = np.concatenate(blocks, axis=2)                       # (N, p, n_nuisance)
        scale = np.std(y, axis=0)
        w = 1.0 / np.where(scale > 0, scale, 1.0)
        A_ls = (R * w[None, :, None]).reshape(N * p, -1)
        rhs = ((y - y_forced) * w[None, :]).reshape(N * p)
        sol, *_ = np.linalg.lstsq(A_ls, rhs, rcond=None)
        y_model = y_forced + np.einsum("kpj,j->kp", R, sol)
        if initial_state == "estimate":
            x0 = sol[:n_x]
        if biases:
            b = sol[-p:]
    units = list(ss.output_units) if ss.output_units else ["" for _ in ss.output_names]
    return RecordCheck(
        t=np.asarray(data.t, float), inputs=u, measured=y, predicted=y_model,
        input_names=list(ss.input_names), output_names=outs, output_units=[units[i] for i in rows],
        x0=x0, bias=b, state_names=list(ss.state_names), metrics=fit_metrics(y, y_model, outs),
        settings={"hold": hold, "initial_state": initial_state, "biases": bool(biases)})


def _simulate_nonlinear(model: NonlinearModel, data: Any, theta: Any, initial_state: str,
                        biases: bool, hold: str | None) -> RecordCheck:
    """:func:`simulate_record` of a nonlinear model: RK4 on the record's absolute inputs (the
    mid-interval hold as FVSysID's input averaging), the initial state from the record's first
    samples (``"zero"``: kept there; ``"estimate"``: adjusted) and the biases by Gauss-Newton on
    these nuisance quantities alone (the initial state enters nonlinearly)."""
    from ..signals.nonlinear import NonlinearSimulator
    rec = absolute_record(data)
    src = str(rec.metadata.get("source", "record"))
    outs = [o for o in model.output_names if o in rec.output_names]
    if not outs:
        raise DataError(f"the record's outputs {rec.output_names} share none with the model's "
                        f"{model.output_names}", source=src, field="output_names",
                        fix="map the model's outputs in the channel map")
    if hold is None:
        hold = str(rec.metadata.get("input_hold", "zoh-mid"))
        hold = hold if hold in ("zoh", "zoh-mid") else "zoh-mid"
    sim = NonlinearSimulator.from_record(model, rec, outputs=outs,
                                         hold="average" if hold == "zoh-mid" else "zoh")
    y = _record_channels(rec, outs, "output")
    th = model.theta0 if theta is None else np.asarray(theta, dtype=float)
    x0 = model.initial_state(rec)
    n, p = x0.size, len(outs)
    mask = np.full(n, initial_state == "estimate")
    b = np.zeros(p)
    scale = np.std(y, axis=0)
    w = 1.0 / np.where(scale > 0, scale, 1.0)
    for _ in range(20 if (mask.any() or biases) else 0):
        s = sim.sensitivities(th, x0, x0_free=mask)
        cols = [s.dy_dx0] + ([np.broadcast_to(np.eye(p), (y.shape[0], p, p))] if biases else [])
        J = np.concatenate(cols, axis=2) * w[None, :, None]
        step, *_ = np.linalg.lstsq(J.reshape(-1, J.shape[2]),
                                   ((y - s.y - b) * w).ravel(), rcond=None)
        x0[mask] += step[:int(mask.sum())]
        if biases:
            b += step[int(mask.sum()):]
        if np.max(np.abs(step) / (np.abs(np.r_[x0[mask], b]) + 1e-6), initial=0.0) < 1e-9:
            break
    y_model = sim.simulate(th, x0) + b
    units = list(model.output_units)
    return RecordCheck(
        t=np.asarray(rec.t, float), inputs=sim.U, measured=y, predicted=y_model,
        input_names=list(model.input_names), output_names=outs,
        output_units=[units[model.output_names.index(o)] for o in outs], x0=x0, bias=b,
        state_names=list(model.state_names), metrics=fit_metrics(y, y_model, outs),
        settings={"hold": hold, "initial_state": initial_state, "biases": bool(biases)})


@dataclass
class FrequencyCheck:
    """A model's frequency response against measured responses (one input)."""

    omega: np.ndarray
    measured: np.ndarray       # (n_freq, p) complex
    predicted: np.ndarray
    input_name: str
    output_names: list[str]
    output_units: list[str]
    metrics: dict[str, dict[str, float]]
    coherence: np.ndarray | None = None      # (n_freq, p) when the data carry it
    #: what the metrics compare: "responses", or "output transforms" (Z = H U) for the Fourier
    #: transform of a record, where the empirical ratio Z/U would weight bins of small ``abs(U)`` up
    basis: str = "responses"

    @property
    def residuals(self) -> np.ndarray:
        return self.measured - self.predicted


def compare_frequency(model: Any, data: Any, theta: Any = None, input_index: int = 0,
                      transient: np.ndarray | None = None) -> FrequencyCheck:
    """Model response at ``data``'s frequencies vs the measured responses, with metrics.

    Parameters
    ----------
    model
        Any :class:`~aeframe.core.model.Model`.
    data
        :class:`~aeframe.core.data.FrequencyResponseData`; ``metadata["coherence"]`` (an H1
        estimate's ``(n_freq, n_out)`` coherence) is carried along when present. For the
        Fourier transform of a record (``metadata["input_transform"]`` = U) the metrics compare
        the output transforms ``Z = H_measured U`` with ``H_model U``, the quantity output error
        in the frequency domain fits; otherwise the responses themselves.
    theta
        Free-parameter values (default: current).
    input_index
        Which input's responses to compare.
    transient
        A record's fitted transient term ``(n_freq, n_compared_outputs)`` (the model outputs
        the data have, in the model's order;
        :func:`aeframe.estimation.transient.transient_term`), added to the model's response:
        what fd-mle fitted.

    Notes
    -----
    For the transform of a record with held inputs (``metadata["input_hold"]`` ``"zoh"`` or
    ``"zoh-mid"`` and ``"sample_time"``) the model's response is the exact sampled one the
    record sees (:func:`aeframe.core.sampling.sampled_response_options`), as fd-mle and fre fit
    it; the continuous response differs by up to ~10 % at the band cap.
    """
    names = list(model.output_names)
    outs = [o for o in names if o in data.output_names]
    if not outs:
        raise DataError(f"the data's outputs {data.output_names} share none with the model's "
                        f"{names}", source=str(data.metadata.get("source", "data")),
                        field="output_names", fix="name the channels alpha, q and/or a_z")
    Hm = model.frequency_response(data.omega, theta, **sampled_response_options(model, data))
    H = _data_input_response(Hm[:, [names.index(o) for o in outs]], list(model.input_names),
                             data, input_index)
    if transient is not None:
        H = H + np.asarray(transient)
    idx = [data.output_names.index(o) for o in outs]
    Z = data.response[:, idx, input_index]
    coh = data.metadata.get("coherence")
    if coh is not None:
        coh = np.asarray(coh, dtype=float)
        coh = coh[:, idx] if coh.ndim == 2 and coh.shape[0] == data.n_freq else None
    units = [data.output_units[i] if data.output_units else "" for i in idx]
    U = data.metadata.get("input_transform")
    if U is not None and np.shape(U) == (data.n_freq,):
        U = np.asarray(U)[:, None]
        metrics, basis = fit_metrics(Z * U, H * U, outs), "output transforms"
    else:
        metrics, basis = fit_metrics(Z, H, outs), "responses"
    return FrequencyCheck(omega=np.asarray(data.omega, float), measured=Z, predicted=H,
                          input_name=data.input_names[input_index], output_names=outs,
                          output_units=units, metrics=metrics, coherence=coh, basis=basis)


def _data_input_response(Hm: np.ndarray, inputs: list[str], data: Any, input_index: int
                         ) -> np.ndarray:
    """The model response ``(n_freq, p)`` comparable with the data's input ``input_index``: the
    model's column of that name, or, for the Fourier transform of a record with measured or
    several commanded inputs (``metadata["input_ratios"]``), ``sum_k H_k U_k/U_ref`` as the data
    are referred (:func:`aeframe.signals.fourier.time_to_frequency`)."""
    label = data.input_names[input_index]
    ratios = list(data.metadata.get("ratio_inputs") or [])
    if ratios and input_index == 0 and all(u in inputs for u in ratios):
        r = np.asarray(data.metadata["input_ratios"])
        H = np.zeros(Hm.shape[:2], dtype=complex) if label in ratios else \
            Hm[..., inputs.index(label)].astype(complex)
        for c, u in enumerate(ratios):
            H = H + Hm[..., inputs.index(u)] * r[:, c, None]
        return H
    return Hm[..., inputs.index(label) if label in inputs else input_index]


def metrics_table(metrics: dict[str, dict[str, float]], units: Sequence[str] | None = None,
                  title: str = "fit metrics") -> str:
    """Plain-text table of :func:`fit_metrics` output, one row per channel."""
    names = list(metrics)
    units = list(units) if units is not None else ["" for _ in names]
    # columns as wide as the longest name (sensor channels: 'a_z@tip_fwd')
    wn = max([10, *(len(n) for n in names)])
    wu = max([7, *(len(u) for u in units)])
    head = f"{'channel':<{wn}} {'unit':<{wu}} {'RMS residual':>13} {'fit %':>8} {'Theil U':>8}"
    lines = [title, head, "-" * len(head)]
    for n, u in zip(names, units, strict=True):
        m = metrics[n]
        lines.append(f"{n:<{wn}} {u:<{wu}} {m['rms']:13.4g} {m['fit_percent']:8.2f} "
                     f"{m['theil']:8.4f}")
    return "\n".join(lines)


#: airspeed change over a record (relative to the trim) above which the constant-q̄
#: linearization's error is worth a note (HFB-320: 8 % gives ~4 % on the moment derivatives)
SPEED_CHANGE_NOTE = 0.03


def speed_notes(model: Any, data: Any) -> list[str]:
    """A note when the record's airspeed changes by more than :data:`SPEED_CHANGE_NOTE` of the
    trim and the model holds the dynamic pressure constant (docs/aircraft_file.md)."""
    if not isinstance(data, TimeSeriesData) or "V" not in data.output_names:
        return []
    if getattr(model, "dynamic_pressure", "measured") != "constant":
        return []
    v0 = (data.metadata.get("trim") or {}).get("V")
    if not v0:
        return []
    dv = data.outputs[:, data.output_names.index("V")]
    change = float(np.ptp(dv)) / float(v0)
    if change <= SPEED_CHANGE_NOTE:
        return []
    return [f"the airspeed changes by {100 * change:.1f} % of the trim over this record while the "
            f"model holds the dynamic pressure at the trim: the aerodynamic terms are then off by "
            f"up to {100 * (2 * change + change**2):.0f} %, which biases the derivatives (HFB-320: "
            "8 % -> ~4 % on Cm); use -o 'dynamic_pressure=\"measured\"' (model option "
            "dynamic_pressure='measured')"]
