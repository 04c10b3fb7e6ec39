"""Fit a recorded manoeuvre (or measured frequency responses) and validate the model on another.

This is the library behind ``aeframe fit`` and ``aeframe validate``; the commands only parse
arguments. :func:`fit_file` loads a data file (``flight-file`` recording or ``frequency-file``
responses, detected from the file), fits a model with an estimator and checks the estimated
model against the same data; :func:`write_fit` writes ``result.json`` (everything needed to
rebuild the model: model name and options, the aircraft's TOML, free/fixed names, every
parameter value; and the provenance of the data with its SHA-256), ``result.nc`` (InferenceData)
and the plots. :func:`validate_file` rebuilds the model from ``result.json`` and runs it on
another record with the same processing.

The check on a recording is a simulation of the recorded input through the estimated model
(:func:`aeframe.inference.validation.simulate_record`) with the initial state and one bias per
output estimated by linear least squares on that record, every model parameter held at its
estimate: the nuisance quantities an engineer allows on a validation manoeuvre, and the only
ones. The fit's own metrics are computed the same way, so validating on the fitted record
reproduces them exactly.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..aero.aircraft import load_aircraft, parse_aircraft
from ..core.data import FrequencyResponseData, TimeSeriesData, check_input_separability
from ..core.errors import DataError, DataWarning, EstimationWarning, InputError, PluginError
from ..core.io import atomic_write_json, atomic_write_text
from ..core.nonlinear import NonlinearModel
from ..core.registry import REGISTRY, get_estimator, get_model
from ..core.result import EstimationResult
from ..core.version import __version__
from ..estimation.transient import transient_term
from ..inference.validation import (
    FrequencyCheck,
    RecordCheck,
    compare_frequency,
    metrics_table,
    residual_autocorrelation,
    simulate_record,
    speed_notes,
)
from .datafiles import SOURCES, detect_source, file_provenance, load_data  # noqa: F401
from .fit_figures import _coherence, _plots, write_mimo_bode
from .resultfile import check_result_record, number

#: Estimator used on a recording when none is named: time-domain output error (the flight-test
#: workhorse; initial state and output biases estimated, colour-corrected bounds). ``fd-mle`` on
#: the record's Fourier transform is the cross-check (``--estimator fd-mle``).
RECORD_ESTIMATOR = "td-mle"
#: Estimator used on measured frequency responses when none is named.
FREQUENCY_ESTIMATOR = "fd-mle"
#: format tag of result.json
RESULT_FORMAT = "aeframe-fit/1"
#: residual autocorrelation: warn when more than this fraction of lags 1..max lie outside the
#: 95 % band (a white sequence leaves about 5 % outside)
COLOURED_FRACTION = 0.10


# ---------------------------------------------------------------------------------------------
# fit
# ---------------------------------------------------------------------------------------------
@dataclass
class FitOutcome:
    """Everything one fit produced.

    Attributes
    ----------
    result
        The estimator's :class:`~aeframe.core.result.EstimationResult`.
    model
        The model, its parameters set to the estimates.
    data
        The data as read (a recording or frequency responses).
    fitted
        What the estimator was given: ``data`` itself, or the recording's Fourier transform.
    check
        The estimated model against ``data`` (:class:`RecordCheck` or :class:`FrequencyCheck`).
    frequency_check
        For a recording fitted in the frequency domain: the model against the transform.
    record
        The JSON-ready ``result.json`` content.
    """

    result: EstimationResult
    model: Any
    data: TimeSeriesData | FrequencyResponseData
    fitted: TimeSeriesData | FrequencyResponseData
    check: RecordCheck | FrequencyCheck
    frequency_check: FrequencyCheck | None
    record: dict[str, Any]
    notes: list[str] = field(default_factory=list)


def _accepts_time_data(name: str) -> bool:
    # by the declared data types: an estimator that takes records (ekf, ukf, td-mle) gets the record
    return any("TimeSeriesData" in str(a)
               for a in getattr(REGISTRY.get("estimator", name), "accepts", ()))


def check_notes(check: RecordCheck | FrequencyCheck) -> list[str]:
    """Warnings an engineer wants from a model check: coloured residuals and channels the model
    does not reproduce (fit below 50 %)."""
    notes = []
    if isinstance(check, RecordCheck):
        _, acf, band = residual_autocorrelation(check.residuals)
        outside = np.mean(np.abs(acf[1:]) > band, axis=0)
        for name, f in zip(check.output_names, outside, strict=True):
            if f > COLOURED_FRACTION:
                notes.append(f"residuals of '{name}' are coloured ({100 * f:.0f} % of the lags "
                             "outside the 95 % whiteness band): model error or unmodelled "
                             "dynamics; white-noise Cramér-Rao bounds are then optimistic")
    for name, m in check.metrics.items():
        if np.isfinite(m["fit_percent"]) and m["fit_percent"] < 50.0:
            notes.append(f"'{name}' is poorly reproduced (fit {m['fit_percent']:.1f} %, Theil "
                         f"U {m['theil']:.2f})")
    return notes


def _check(model: Any, data: Any, theta: Any) -> RecordCheck | FrequencyCheck:
    if isinstance(data, TimeSeriesData):
        return simulate_record(model, data, theta)
    return compare_frequency(model, data, theta)


def frequency_check(model: Any, fitted: FrequencyResponseData, info: Mapping[str, Any]
                    ) -> FrequencyCheck:
    """The fit report's check of a record's transform against the fitted ``model``: what
    fd-mle fitted, the exact sampled response of a held record
    (:func:`~aeframe.inference.validation.compare_frequency`) plus the record's transient term
    when the fit estimated it (``info["transient_dx"]``)."""
    outs = [o for o in model.output_names if o in fitted.output_names]
    return compare_frequency(model, fitted, None,
                             transient=transient_term(model, fitted, dict(info), outs))


def _check_record(check: RecordCheck | FrequencyCheck) -> dict[str, Any]:
    out: dict[str, Any] = {"metrics": check.metrics}
    if isinstance(check, RecordCheck):
        out["nuisance"] = {"x0": dict(zip(check.state_names, check.x0.tolist(), strict=True)),
                           "bias": dict(zip(check.output_names, check.bias.tolist(), strict=True))}
        out["check"] = check.settings
    return out


def fit_file(data_path: str | Path, aircraft: Any, *, channels: Any = None,
             model: str = "rigid", model_options: Mapping[str, Any] | None = None,
             estimator: str | None = None, settings: Mapping[str, Any] | None = None,
             window: Sequence[float] | None = None, source: str | None = None,
             band: Sequence[float] | None = None, trim: str | None = "initial",
             trim_duration: float = 1.0, trim_zero: Sequence[str] = (),
             variable: str | None = None, delimiter: str | None = None,
             sample_rate: float | None = None) -> FitOutcome:
    """Fit ``model`` of ``aircraft`` to a data file with ``estimator`` and check the result.

    Parameters
    ----------
    data_path
        Recording or frequency-response file (see :func:`load_data`).
    aircraft
        Built-in name, TOML path or :class:`~aeframe.aero.aircraft.Aircraft`.
    channels, window, source, trim, trim_duration, trim_zero, variable, delimiter, sample_rate
        See :func:`load_data`. The data checks of a recording (units that flight physics
        contradicts, a trim window that is not steady: ``metadata["data_checks"]``) join the
        result's warnings and flag it (:meth:`~aeframe.core.result.EstimationResult.add_checks`).
    model, model_options
        Model plugin and its options (``keep``, ``free``, ``fixed``, ``values``, ...).
    estimator, settings
        Estimator plugin and its settings. Default :data:`RECORD_ESTIMATOR` on recordings,
        :data:`FREQUENCY_ESTIMATOR` on frequency responses.
    band
        ``(low, high)`` rad/s of the Fourier transform when a recording is fitted by a
        frequency-domain estimator (default: the band the input excites).

    Returns
    -------
    FitOutcome
    """
    ac = load_aircraft(aircraft)
    data, spec = _load_quietly(data_path, source, aircraft=ac, channels=channels, window=window,
                               trim=trim, trim_duration=trim_duration, trim_zero=trim_zero,
                               variable=variable, delimiter=delimiter, sample_rate=sample_rate)
    recording = isinstance(data, TimeSeriesData)
    name = estimator or (RECORD_ESTIMATOR if recording else FREQUENCY_ESTIMATOR)
    est = get_estimator(name, **dict(settings or {}))
    mdl = get_model(model, ac, **dict(model_options or {}))
    band_t = None
    if band is not None:
        try:
            band_t = tuple(float(b) for b in band)
        except (TypeError, ValueError):
            band_t = ()
        if len(band_t) != 2 or not 0 <= band_t[0] < band_t[1]:
            raise InputError(f"band must be LOW HIGH in rad/s with 0 <= LOW < HIGH, got {band}",
                             field="band", fix="e.g. --band 0.5 8")
    fitted: TimeSeriesData | FrequencyResponseData
    if isinstance(data, TimeSeriesData) and not _accepts_time_data(name):
        fitted = data.to_frequency_data(band=band_t)
    else:
        if band_t is not None:
            raise InputError(f"--band sets the Fourier transform of a recording for a "
                             f"frequency-domain estimator; '{name}' on this data uses none",
                             field="band", fix="drop --band")
        fitted = data
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", EstimationWarning)
        result = est.fit(mdl, fitted)
    msgs = list(result.warnings)
    msgs += [str(w.message) for w in caught if issubclass(w.category, EstimationWarning)
             and str(w.message) not in msgs]
    if fitted is not data:      # the record's transform has no time history to check
        msgs += [n for n in check_input_separability(data, mdl) if n not in msgs]
    # the record's own checks first: a wrong unit explains the misfit warnings after it
    checks = list(data.metadata.get("data_checks", []))
    result.warnings = []
    result.add_checks(checks)
    msgs = result.warnings + [m for m in msgs if m not in result.warnings]
    if list(result.parameter_names) != list(mdl.free_names):
        raise DataError(f"estimator returned parameters {result.parameter_names}, the model frees "
                        f"{mdl.free_names}", field="parameters", fix="report this as a bug")
    mdl.parameters.set_values(result.estimates)
    check = _check(mdl, data, None)
    fcheck = (frequency_check(mdl, fitted, result.info)
              if recording and isinstance(fitted, FrequencyResponseData) else None)
    notes = check_notes(check) + speed_notes(mdl, data)
    run_settings = {
        "model": model, "model_options": dict(model_options or {}), "estimator": name,
        "estimator_settings": dict(settings or {}), "source": spec["source"],
        "window": spec.get("window"), "band": band_t,
        "fitted_domain": "frequency" if isinstance(fitted, FrequencyResponseData) else "time",
        "trim": spec.get("trim"), "trim_duration": spec.get("trim_duration"),
        "trim_zero": spec.get("trim_zero", [])}
    if isinstance(fitted, FrequencyResponseData) and recording:
        run_settings["fitted_band"] = [float(fitted.omega[0]), float(fitted.omega[-1])]
        run_settings["fitted_n_freq"] = int(fitted.n_freq)
    record = {
        "format": RESULT_FORMAT, "aeframe_version": __version__,
        "parameters": list(result.parameter_names), "estimates": result.estimates,
        "std": result.std, "covariance": result.covariance.tolist(),
        "units": dict(result.units), "settings": run_settings,
        "model": {"name": model, "options": dict(model_options or {}),
                  "free": list(mdl.free_names),
                  "fixed": [n for n in mdl.parameters.names if n not in mdl.free_names],
                  "values": dict(zip(mdl.parameters.names,
                                     mdl.parameters.full_vector().tolist(), strict=True))},
        "aircraft": {"name": ac.name, "source": ac.source, "toml": ac.to_toml()},
        "data": spec, **_check_record(check),
        "fit": {"converged": bool(result.converged), "n_iterations": int(result.n_iterations),
                "cost": float(result.cost), "log_likelihood": float(result.log_likelihood),
                "message": result.message},
        "warnings": msgs + notes, "flagged": result.flagged,
    }
    if fcheck is not None:
        record["frequency_metrics"] = fcheck.metrics
    result.warnings = msgs
    return FitOutcome(result, mdl, data, fitted, check, fcheck, record, notes)


def _load_quietly(path: Any, source: str | None, **kw: Any
                  ) -> tuple[TimeSeriesData | FrequencyResponseData, dict[str, Any]]:
    """:func:`load_data` with its data warnings held back: they are in the data's
    ``metadata["data_checks"]`` and reach the user once, in the report and the result."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        return load_data(path, source, **kw)


def _correlation_table(result: EstimationResult) -> str:
    names = result.parameter_names
    if not names:
        return ""
    R = result.correlation
    w = max(8, *(len(n) for n in names))
    lines = ["correlation", " " * (w + 1) + " ".join(f"{n:>{w}}" for n in names)]
    for i, n in enumerate(names):
        lines.append(f"{n:<{w}} " + " ".join(f"{R[i, j]:>{w}.3f}" if j <= i else " " * w
                                             for j in range(len(names))))
    return "\n".join(lines)


def _units(check: RecordCheck | FrequencyCheck) -> list[str]:
    return list(check.output_units)


def _data_line(spec: Mapping[str, Any]) -> str:
    if spec["source"] == "flight-file":
        kept = spec.get("trim_kept") or {}
        keep = ("; trim of " + ", ".join(f"{k} kept (window mean {v:.3g})" for k, v in kept.items())
                if kept else "")
        return (f"data: {spec['name']} (flight-file, sha256 {spec['sha256'][:12]}...), "
                f"{spec['n_samples']} samples at {spec['sample_rate']:g} Hz, "
                f"t = {spec['t_start']:g}..{spec['t_end']:g} s{keep}")
    return (f"data: {spec['name']} (frequency-file, sha256 {spec['sha256'][:12]}...), "
            f"{spec['n_freq']} frequencies {spec['omega_min']:g}..{spec['omega_max']:g} rad/s")


def _check_text(check: RecordCheck | FrequencyCheck, what: str) -> str:
    if isinstance(check, RecordCheck):
        head = (f"{what}: simulation of the recorded input through the estimated model "
                "(initial state and output biases estimated on this record)")
    else:
        head = f"{what}: model vs measured frequency responses"
    return metrics_table(check.metrics, _units(check), head)


def fit_report(outcome: FitOutcome) -> str:
    """The text ``aeframe fit`` prints: data, estimates and std, correlation, fit metrics,
    warnings."""
    r, rec = outcome.result, outcome.record
    s = rec["settings"]
    lines = [_data_line(rec["data"]),
             *[f"note: {n}" for n in rec["data"].get("notes", [])],
             f"model: {s['model']} {s['model_options'] or ''} of {rec['aircraft']['name']}; "
             f"estimator {s['estimator']} {s['estimator_settings'] or ''}".replace("  ", " ")]
    if s.get("fitted_band"):
        lines.append(f"fitted in the frequency domain: {s['fitted_n_freq']} Fourier bins in "
                     f"{s['fitted_band'][0]:.3g}..{s['fitted_band'][1]:.3g} rad/s")
    summary = r.summary().splitlines()
    lines += ["", *[ln for ln in summary if not ln.startswith("warning:")], ""]
    corr = _correlation_table(r)
    if corr:
        lines += [corr, ""]
    lines.append(_check_text(outcome.check, "fit metrics"))
    if outcome.frequency_check is not None:
        lines += ["", metrics_table(outcome.frequency_check.metrics,
                                    _units(outcome.frequency_check),
                                    "frequency-domain fit metrics (model vs the record's "
                                    "Fourier transform, on the output transforms Z = H U)")]
    if rec["warnings"]:
        lines += ["", *[f"warning: {w}" for w in rec["warnings"]]]
    return "\n".join(lines)


#: every file :func:`write_fit` may write (those a run does not write are removed from ``out``)
FIT_FILES = ("result.json", "summary.txt", "result.nc", "time_fit.png", "residuals.png",
             "bode_fit.png", "bode_mimo.png")
#: every file :func:`write_validation` may write
VALIDATION_FILES = ("validation.json", "validation.txt", "time_fit.png", "residuals.png",
                    "bode_fit.png", "bode_mimo.png")


def _remove_stale(out: Path, names: Sequence[str]) -> None:
    """Remove ``names`` from ``out`` before a run writes there: a plot of the previous fit (a
    frequency-domain Bode plot beside a new time-domain fit, say) must not stay beside the new
    result."""
    for name in names:
        (out / name).unlink(missing_ok=True)


def output_lock(out: str | Path) -> Any:
    """An exclusive lock on an output folder of ``aeframe fit``/``validate`` (created now; an
    :class:`~aeframe.core.errors.InputError` when it is a file or not writable), so two runs
    cannot write into one folder; use as a context manager around the fit and the writing."""
    from ..core.io import ensure_output_dir
    from .store import StudyLock
    return StudyLock(ensure_output_dir(out), what="output folder")


def _fit_inference_data(outcome: FitOutcome) -> Any:
    """InferenceData of a fit with observed data and posterior-predictive responses, so that
    ``aeframe plot ppc`` works on every ``result.nc`` ``aeframe fit`` writes: the fitted
    frequency responses, or for a recording fitted in the time domain its Fourier transform
    over the band the input excites (the Bode view of the same record)."""
    r = outcome.result
    if r.idata is not None:          # samples of their own (mcmc)
        return r.idata
    fitted = outcome.fitted
    if not isinstance(fitted, FrequencyResponseData) and isinstance(fitted, TimeSeriesData):
        try:
            fitted = fitted.to_frequency_data()
        except InputError:
            # a record too short or unexcited for a transform: the posterior alone; ppc then
            # says there are no observed data
            return r.to_inference_data()
    model = outcome.model
    if isinstance(fitted, FrequencyResponseData) and "reference_input" in fitted.metadata:
        # several effectors excited at once: the transform is referred to one input per
        # frequency, the model seen through its input ratios (as fd-mle fitted it)
        from ..estimation.frequency import frequency_view
        model, hold = frequency_view(model, fitted)
        if hold:
            return r.to_inference_data()
    elif isinstance(fitted, FrequencyResponseData) and outcome.fitted is not fitted \
            and list(fitted.input_names) != list(model.input_names):
        # a model with inputs the transform has no column for (scheduled terms of a measured
        # dynamic pressure, offsets): no frequency-domain view of its fit
        return r.to_inference_data()
    return r.to_inference_data(model=model, data=fitted)


def write_fit(outcome: FitOutcome, out: str | Path, *, netcdf: bool = True,
              plots: bool = True) -> list[Path]:
    """Write ``result.json``, ``summary.txt``, ``result.nc`` (InferenceData; with the model and
    frequency data: posterior-predictive responses and pointwise log-likelihood) and the plots
    (``time_fit.png``, ``residuals.png``, ``bode_fit.png``) into ``out``, each file atomically.
    ``netcdf``/``plots`` False skip those files; every other file of :data:`FIT_FILES` (a
    previous fit's) is removed first. Returns the paths written."""
    from ..core.io import ensure_output_dir
    out = ensure_output_dir(out)
    _remove_stale(out, FIT_FILES)
    paths = [atomic_write_json(out / "result.json", outcome.record),
             atomic_write_text(out / "summary.txt", fit_report(outcome) + "\n")]
    if netcdf:
        from ..inference.adapter import save_netcdf
        paths.append(save_netcdf(_fit_inference_data(outcome), out / "result.nc"))
    if plots:
        coh = (_coherence(outcome.data, outcome.frequency_check.output_names)
               if outcome.frequency_check is not None else None)
        paths += _plots(outcome.check, outcome.frequency_check, out,
                        f"fit: {outcome.record['data']['name']}", coh)
        # several control effectors: the MIMO Bode of the record beside the per-output plots
        paths += write_mimo_bode(outcome.model, outcome.data, out,
                                 f"fit: {outcome.record['data']['name']}")
    return paths


# ---------------------------------------------------------------------------------------------
# validate
# ---------------------------------------------------------------------------------------------
def read_result(path: str | Path) -> dict[str, Any]:
    """Read and check a ``result.json`` written by :func:`write_fit`.

    Every field is checked for presence and type
    (:func:`aeframe.studies.resultfile.check_result_record`): a lost or mistyped field is a
    :class:`~aeframe.core.errors.DataError` naming it, never a ``KeyError`` in the rebuild."""
    p = Path(path)
    if not p.is_file():
        raise DataError("result file not found", source=str(p),
                        fix="give the result.json that 'aeframe fit --out DIR' wrote")
    try:
        rec = json.loads(p.read_text("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"not valid JSON ({exc})", source=str(p),
                        fix="give the result.json that 'aeframe fit' wrote") from None
    return check_result_record(rec, str(p), RESULT_FORMAT)


def rebuild_model(record: Mapping[str, Any], source: str = "result.json") -> Any:
    """The estimated model from a ``result.json`` record: the model plugin with its options, the
    embedded aircraft, the fixed parameters at ``model.values``, the free ones at the
    ``estimates`` (which win where ``model.values`` disagrees, see :func:`estimate_mismatch`)
    and the free/fixed split of the fit."""
    ac = parse_aircraft(record["aircraft"]["toml"], source=f"{source} (embedded aircraft)")
    m = record["model"]
    try:
        mdl = get_model(m["name"], ac, **dict(m.get("options", {})))
    except (PluginError, InputError) as exc:
        # the plugin's own message (no such plugin, a bad option), said of this file's field
        field = "model.name" if isinstance(exc, PluginError) else "model.options"
        raise DataError(f"the model cannot be rebuilt: {exc}", source=source, field=field,
                        fix="restore the field as 'aeframe fit' wrote it (and install the "
                            "plugin that fitted it)") from None
    values = dict(m.get("values", {}))
    unknown = [n for n in values if n not in mdl.parameters]
    if unknown:
        raise DataError(f"the model '{m['name']}' has no parameter(s) {unknown}", source=source,
                        field="model.values", fix="rebuild with the aeframe that wrote the result")
    # the estimates are the result: the model runs at them (model.values repeats them for the
    # free parameters and adds the fixed ones; where the two disagree the estimates win)
    for what, vals in (("model.values", values),
                       ("estimates", {n: float(record["estimates"][n])
                                      for n in record["parameters"]})):
        for n, v in vals.items():
            try:
                mdl.parameters.set_values({n: v})
            except InputError as exc:
                raise DataError(f"{n} = {v!r} cannot be set: {exc}", source=source,
                                field=f"{what}.{n}", fix="restore the value 'aeframe fit' wrote"
                                ) from None
    mdl.parameters.set_free(mdl.parameters.names, False)
    mdl.parameters.set_free(list(m.get("free", record["parameters"])), True)
    if list(mdl.free_names) != list(record["parameters"]):
        raise DataError(f"rebuilt model frees {mdl.free_names}, the result has "
                        f"{record['parameters']}", source=source, field="parameters",
                        fix="rebuild with the aeframe that wrote the result")
    return mdl


def estimate_mismatch(record: Mapping[str, Any], rtol: float = 1e-12) -> list[str]:
    """Free parameters whose ``estimates`` differ from ``model.values`` in a ``result.json``
    record (``aeframe fit`` writes them equal: a difference means the file was edited)."""
    values = record["model"].get("values", {})
    out = []
    for n in record["parameters"]:
        e, v = float(record["estimates"][n]), values.get(n)
        if v is not None and abs(e - float(v)) > rtol * max(abs(e), abs(float(v)), 1e-300):
            out.append(n)
    return out


@dataclass
class ValidationOutcome:
    """A fitted model run on another data set."""

    model: Any
    data: TimeSeriesData | FrequencyResponseData
    check: RecordCheck | FrequencyCheck
    fit_record: dict[str, Any]
    record: dict[str, Any]


def validate_file(result_path: str | Path, data_path: str | Path, *, channels: Any = None,
                  window: Sequence[float] | None = None, source: str | None = None,
                  variable: str | None = None, delimiter: str | None = None,
                  sample_rate: float | None = None, trim: str | None = None,
                  trim_duration: float | None = None) -> ValidationOutcome:
    """Run the model of ``result_path`` on another data file and report the same metrics.

    Parameters
    ----------
    result_path
        ``result.json`` of :func:`write_fit`.
    data_path
        The validation record (or frequency responses).
    channels
        Channel map; default the fit's (stored in ``result.json``).
    window
        ``(T0, T1)`` of the validation record (default: all of it).
    source
        Data source; default: the fit's when the file type agrees, else detected.
    variable, delimiter, sample_rate
        How to read the recording (see :func:`load_data`); default the fit's.
    trim, trim_duration
        Trim removal (``"initial"``, ``"mean"`` or ``"none"``); default the fit's.

    The record's data checks (:mod:`aeframe.signals.plausibility`) are warnings of the
    validation, and flag it (``record["flagged"]``).
    """
    fit = read_result(result_path)
    mdl = rebuild_model(fit, str(result_path))
    s = fit["settings"]
    source = source or detect_source(data_path)
    if channels is None and source == "flight-file":
        channels = fit["data"].get("channels")
    recording = source == "flight-file"
    if trim is None:
        trim = s.get("trim", "initial") if recording else None
    trim = None if trim == "none" else trim
    trim_duration = trim_duration or s.get("trim_duration") or 1.0
    trim_zero = (s.get("trim_zero") or []) if recording else []
    read = (fit["data"].get("read") or {}) if recording else {}
    try:
        data, spec = _load_quietly(data_path, source,
                                   aircraft=mdl.aircraft if hasattr(mdl, "aircraft") else None,
                                   channels=channels, window=window, trim=trim,
                                   trim_duration=trim_duration, trim_zero=trim_zero,
                                   variable=variable or read.get("variable"),
                                   delimiter=delimiter or read.get("delimiter"),
                                   sample_rate=sample_rate or read.get("sample_rate"))
    except DataError as exc:
        if exc.field != "trim_zero":
            raise
        # the record's own fix (a trim_zero argument) is not the user's to give here
        what = str(exc).partition(" Fix: ")[0]
        raise DataError(f"the fit kept the trim of {trim_zero} (settings.trim_zero of "
                        f"{result_path}), which this record cannot: {what}",
                        source=str(data_path), field="settings.trim_zero",
                        fix="validate on a record with those channels (map them with "
                            "--channels), or refit without --trim-zero") from None
    check = _check(mdl, data, None)
    # a trim window that is not steady does not matter to a model without an integrator: the
    # initial state and output biases estimated on the record absorb a constant input offset
    # exactly (so a validation window may start mid-manoeuvre); with a theta state it does
    states = (mdl.state_names if isinstance(mdl, NonlinearModel)
              else getattr(mdl.statespace(), "state_names", []))
    integrator = "theta" in states
    data_notes = [c["message"] for c in data.metadata.get("data_checks", [])
                  if integrator or c.get("name") != "data:trim_window"]
    notes = data_notes + check_notes(check)
    edited = estimate_mismatch(fit)
    if edited:
        notes.insert(0, f"{result_path}: the estimates of {edited} differ from model.values (the "
                        "file was edited after the fit); the model was run at the estimates")
    same = (spec["sha256"] == fit["data"].get("sha256")
            and spec.get("window") == _tuple(fit["data"].get("window")))
    if same:
        notes.insert(0, "validation data are the fitted data (same file and window): this "
                        "re-checks the fit, it does not validate the model")
    record = {"format": "aeframe-validation/1", "aeframe_version": __version__,
              "result": str(Path(result_path).resolve()),
              "fit_data": {k: fit["data"].get(k) for k in ("name", "sha256", "window")},
              "model": fit["model"]["name"],
              "estimates": dict(zip(mdl.free_names, mdl.theta0.tolist(), strict=True)),
              "data": spec,
              **_check_record(check), "fit_metrics": fit.get("metrics"),
              "warnings": notes, "flagged": bool(data_notes)}
    return ValidationOutcome(mdl, data, check, fit, record)


def _tuple(w: Any) -> tuple[float, float] | None:
    return None if w is None else (float(w[0]), float(w[1]))


def validation_report(outcome: ValidationOutcome) -> str:
    """The text ``aeframe validate`` prints: the data, the metrics beside the fit's, warnings."""
    rec = outcome.record
    lines = [_data_line(rec["data"]),
             f"model: {outcome.fit_record['model']['name']} estimated by "
             f"{outcome.fit_record['settings']['estimator']} on "
             f"{outcome.fit_record['data'].get('name')}", "",
             _check_text(outcome.check, "validation metrics")]
    fm = rec.get("fit_metrics") or {}
    shared = [n for n in outcome.check.metrics if n in fm]
    if shared:
        lines += ["", "fit % on the fitted record vs this one"]
        wn = max(len(n) for n in shared)
        for n in shared:
            lines.append(f"  {n:<{wn}} {number(fm[n]['fit_percent']):8.2f} -> "
                         f"{outcome.check.metrics[n]['fit_percent']:8.2f}")
    if rec["warnings"]:
        lines += ["", *[f"warning: {w}" for w in rec["warnings"]]]
    return "\n".join(lines)


def write_validation(outcome: ValidationOutcome, out: str | Path, *, plots: bool = True
                     ) -> list[Path]:
    """Write ``validation.json``, ``validation.txt`` and (``plots``) the plots into ``out``
    (every other file of :data:`VALIDATION_FILES`, a previous run's, is removed first)."""
    from ..core.io import ensure_output_dir
    out = ensure_output_dir(out)
    _remove_stale(out, VALIDATION_FILES)
    paths = [atomic_write_json(out / "validation.json", outcome.record),
             atomic_write_text(out / "validation.txt", validation_report(outcome) + "\n")]
    if plots:
        label = f"validation: {outcome.record['data']['name']}"
        paths += _plots(outcome.check, None, out, label)
        # several control effectors: the new record's MIMO responses against the fitted model
        paths += write_mimo_bode(outcome.model, outcome.data, out, label)
    return paths
