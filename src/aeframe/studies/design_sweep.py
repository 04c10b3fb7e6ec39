"""Design sweeps in a study: ``[[design]]`` sections whose jobs are predictions, not flights.

Each ``[[design]]`` section lists planned-manoeuvre options (aircraft, effector sets, input kinds,
record lengths, sample rates, amplitudes, sensor noise per channel); every list is a sweep axis
and the designs are their product, as a study's frequency scales and noise levels are. One
:class:`DesignJob` per design runs :func:`aeframe.studies.design.predict` for the section's
models and estimators; its record (``jobs/<id>.json``, written atomically by the job store, so a
resumed study skips it) holds one row per model x estimator x parameter. The report gathers the
rows into ``design_sweep.csv`` and a report section (:func:`design_section`).

This module validates the sections (:func:`check_design`, called by the spec parser), expands
them (:func:`expand_design_jobs`), runs a job (:func:`run_design_job`) and summarizes the rows;
it imports neither the parser nor the runner nor the report, which import it.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import socket
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..core.errors import AeframeError, InputError
from .jobs import _sha, _slug, expand_jobs, failed_job

if TYPE_CHECKING:
    from .schema import DesignSection, StudySpec

#: input kinds a design may sweep (``multisine``: the Experiment's default input)
INPUT_KINDS = ("multisine", "doublet", "3211", "sweep", "logsweep")

#: columns of ``design_sweep.csv``: one row per design x model x estimator x parameter
DESIGN_COLUMNS = ("job_id", "design", "aircraft", "effectors", "input", "duration", "sample_rate",
                  "amplitude_deg", "noise_std", "model", "estimator", "parameter", "truth",
                  "estimate", "std", "std_reported", "bias", "bias_over_std", "moved",
                  "noncentrality", "dof", "detection_power", "adequacy_fires", "converged",
                  "target_std", "required_duration")

#: the design keys that tell two designs apart in the report
DESIGN_KEYS = ("design", "aircraft", "effectors", "input", "duration", "sample_rate",
               "amplitude_deg", "noise_std")


@dataclass
class DesignJob:
    """One design of a ``[[design]]`` sweep: a prediction for every model and estimator.

    Everything a worker needs is in the job (the aircraft travels as TOML text)."""

    id: str
    index: int
    design: str
    aircraft: str
    aircraft_source: str
    aircraft_sha: str
    aircraft_toml: str
    effectors: list[str]
    input: str
    duration: float
    sample_rate: float
    amplitude_deg: float
    noise_std: dict[str, float]
    models: dict[str, dict[str, Any]]
    estimators: list[str]
    target_std: dict[str, float]
    kind: str = "design"
    netcdf: bool = False

    def record(self) -> dict[str, Any]:
        """The job's identity as plain data (for JSON records and the manifest)."""
        d = dataclasses.asdict(self)
        d.pop("aircraft_toml")
        return d


# ---------------------------------------------------------------------------------------------
# the planned manoeuvre of a design
# ---------------------------------------------------------------------------------------------
def planned_input(kind: str, aircraft: Any, effectors: Sequence[str], duration: float,
                  sample_rate: float, amplitude_deg: float) -> Any:
    """The :class:`~aeframe.studies.experiment.Experiment` ``input`` of an input kind: ``None``
    for ``multisine`` (the Experiment's default, ``amplitude_deg`` peak), else an
    :func:`~aeframe.signals.inputs.design_input` spec at ``amplitude_deg`` (in rad; sweeps over
    the default band and the whole record), one per moved effector on an aircraft with several
    controls."""
    import numpy as np

    from .experiment import default_band
    if kind == "multisine":
        return None
    spec: dict[str, Any] = {"kind": kind, "amplitude": float(np.deg2rad(amplitude_deg))}
    if kind in ("sweep", "logsweep"):
        lo, hi = default_band(aircraft, float(duration), float(sample_rate))
        spec.update(omega_min=lo, omega_max=hi, duration=float(duration))
    controls = [c.name for c in getattr(aircraft, "controls", [])] or ["delta"]
    return {e: dict(spec) for e in effectors} if len(controls) > 1 else spec


def experiment_of(job: DesignJob, aircraft: Any) -> Any:
    """The :class:`~aeframe.studies.experiment.Experiment` a design job predicts."""
    from .experiment import Experiment
    effectors = job.effectors or [c.name for c in getattr(aircraft, "controls", [])] or None
    return Experiment(aircraft, input=planned_input(job.input, aircraft, effectors or ["delta"],
                                                    job.duration, job.sample_rate,
                                                    job.amplitude_deg),
                      duration=job.duration, sample_rate=job.sample_rate,
                      noise_std=dict(job.noise_std), amplitude_deg=job.amplitude_deg,
                      effectors=job.effectors or None)


# ---------------------------------------------------------------------------------------------
# validation and expansion
# ---------------------------------------------------------------------------------------------
def _positive_list(values: Sequence[float], fld: str, err, example: str) -> None:
    if not values:
        raise err("is empty", fld, f"give at least one value, e.g. {example}")
    for v in values:
        if not v > 0:
            raise err(f"value {v} is not > 0", fld, f"give positive values, e.g. {example}")
    if len(set(values)) != len(values):
        raise err(f"lists a value twice: {list(values)}", fld, "list each value once")


def _load(src: str, base: Path, fld: str, err) -> Any:
    from ..aero.aircraft import BUILTIN_AIRCRAFT, load_aircraft, looks_like_path
    cand = base / src
    builtin = src.lower() in BUILTIN_AIRCRAFT and not looks_like_path(src)
    path = str(cand) if not builtin and not Path(src).is_absolute() and cand.exists() else src
    try:
        return load_aircraft(path), path
    except AeframeError as exc:
        raise err(f"cannot load aircraft '{src}': {exc}", fld,
                  "give a label of [[aircraft]], c2, c3 or an aircraft TOML path (relative to "
                  "the spec file)") from None


def _bare(exc: InputError) -> str:
    """An InputError's message without its field prefix and fix (re-raised under a spec key)."""
    text = str(exc).removeprefix(f"field '{exc.field}': ") if exc.field else str(exc)
    return text.partition(" Fix: ")[0]


def check_design(sections: Sequence[DesignSection], resolved: Mapping[str, Any], base: Path,
                 err) -> tuple[list[DesignSection], dict[str, Any]]:
    """Validate ``[[design]]`` sections before anything runs; returns them normalized (labels,
    aircraft as labels, noise values as lists) and ``{aircraft label: Aircraft}``.

    ``err(message, field, fix)`` makes the spec parser's named error (file, field, fix)."""
    from ..core.registry import available
    aircraft: dict[str, Any] = {}
    labels: list[str] = []
    for i, d in enumerate(sections, start=1):
        where = f"design[{i}]"
        d.label = d.label or ("design" if i == 1 else f"design{i}")
        if d.label in labels:
            raise err(f"label '{d.label}' is used twice", f"{where}.label",
                      "give each [[design]] its own label = \"...\"")
        labels.append(d.label)
        if not d.aircraft:
            if not resolved:
                raise err("no aircraft to design for", f"{where}.aircraft",
                          "give aircraft = [\"c2\"] (or add [[aircraft]] tables)")
            d.aircraft = list(resolved)
        names = []
        for src in d.aircraft:
            if src in resolved:
                aircraft[src] = resolved[src]
                names.append(src)
                continue
            ac, _ = _load(src, base, f"{where}.aircraft", err)
            aircraft[ac.name] = ac
            names.append(ac.name)
        if len(set(names)) != len(names):
            raise err(f"lists an aircraft twice: {d.aircraft}", f"{where}.aircraft",
                      "list each aircraft once")
        d.aircraft = names
        _positive_list(d.duration, f"{where}.duration", err, "duration = [20.0, 40.0]")
        _positive_list(d.sample_rate, f"{where}.sample_rate", err, "sample_rate = [50.0]")
        _positive_list(d.amplitude_deg, f"{where}.amplitude_deg", err, "amplitude_deg = [1.0, 2.0]")
        if not d.input or len(set(d.input)) != len(d.input):
            raise err(f"must list distinct input kinds, got {d.input}", f"{where}.input",
                      f"e.g. input = [\"multisine\", \"3211\"] (kinds: {list(INPUT_KINDS)})")
        for kind in d.input:
            if kind not in INPUT_KINDS:
                raise err(f"unknown input kind '{kind}'", f"{where}.input",
                          f"use one of {list(INPUT_KINDS)}")
        if len(set(d.effectors)) != len(d.effectors):
            raise err(f"lists an effector set twice: {d.effectors}", f"{where}.effectors",
                      "list each set once")
        d.noise_std = _check_noise(d.noise_std, f"{where}.noise_std", err)
        _check_predictors(d, aircraft, where, err, set(available("model")),
                          set(available("estimator")))
        for p, v in d.target_std.items():
            if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0:
                raise err(f"target std of {p} must be a positive number, got {v!r}",
                          f"{where}.target_std.{p}", "e.g. target_std = { Cm_alpha = 0.01 }")
        d.target_std = {str(p): float(v) for p, v in d.target_std.items()}
        _check_targets(d, aircraft, where, err)
        for job in _design_points(d, aircraft):
            _check_point(job, aircraft[job.aircraft], where, err)
    return list(sections), aircraft


def _check_targets(d: DesignSection, aircraft: Mapping[str, Any], where: str, err) -> None:
    """Every target std names a free parameter of a predicted model (a typo would leave the
    report without its record length, silently)."""
    from ..core.registry import get_model
    if not d.target_std:
        return
    free = {n for lab in d.aircraft for name, opts in _models(d, aircraft[lab]).items()
            for n in get_model(name, aircraft[lab], **opts).free_names}
    for p in d.target_std:
        if p not in free:
            raise err(f"target std of '{p}', which no predicted model estimates",
                      f"{where}.target_std.{p}", f"name a free parameter: {sorted(free)}")


def _check_noise(noise: Mapping[str, Any], fld: str, err) -> dict[str, Any]:
    out: dict[str, list[float]] = {}
    for ch, v in noise.items():
        values = v if isinstance(v, list) else [v]
        if not values:
            raise err("is empty", f"{fld}.{ch}", "give a std or a list of them")
        for x in values:
            if isinstance(x, bool) or not isinstance(x, int | float) or not (
                    math.isfinite(x) and x > 0):
                raise err(f"noise std {x!r} of '{ch}' is not a positive number", f"{fld}.{ch}",
                          "give the sensor's noise std in channel units (rad, rad/s, g), e.g. "
                          "a_z = [0.005, 0.01]")
        if len(set(values)) != len(values):
            raise err(f"lists a value twice: {values}", f"{fld}.{ch}", "list each value once")
        out[str(ch)] = [float(x) for x in values]
    return out


def _check_predictors(d: DesignSection, aircraft: Mapping[str, Any], where: str, err,
                      models: set[str], estimators: set[str]) -> None:
    from ..core.registry import get_model
    for name in d.models:
        if name not in models:
            raise err(f"unknown model '{name}'", f"{where}.models",
                      f"use registered models: {sorted(models)}")
    for name, opts in d.model_options.items():
        if d.models and name not in d.models:
            raise err(f"options for model '{name}', which the design does not list",
                      f"{where}.model_options.{name}", f"give options for {d.models}")
        if not isinstance(opts, dict):
            raise err(f"must be a table, got {opts!r}", f"{where}.model_options.{name}",
                      "e.g. model_options = { truncated = { keep = [1] } }")
    if not d.estimators or len(set(d.estimators)) != len(d.estimators):
        raise err(f"must list distinct estimators, got {d.estimators}", f"{where}.estimators",
                  "e.g. estimators = [\"td-mle\"]")
    for name in d.estimators:
        if name not in estimators:
            raise err(f"unknown estimator '{name}'", f"{where}.estimators",
                      f"use registered estimators: {sorted(estimators)}")
    for lab in d.aircraft:
        for name, opts in _models(d, aircraft[lab]).items():
            try:
                get_model(name, aircraft[lab], **opts)
            except AeframeError as exc:
                raise err(f"model '{name}' rejects its options on aircraft '{lab}': {exc}",
                          f"{where}.model_options.{name}", "correct the model options") from None


def _check_point(job: DesignJob, ac: Any, where: str, err) -> None:
    """Build the design's Experiment (band, Nyquist, effectors, noise) and check that the input
    fits in the record, without computing the (possibly slow to phase-optimize) input."""
    import numpy as np

    from ..signals.inputs import design_input
    controls = [c.name for c in getattr(ac, "controls", [])] or ["delta"]
    bad = [e for e in job.effectors if e not in controls]
    if bad:
        raise err(f"aircraft '{job.aircraft}' has no effector {bad}", f"{where}.effectors",
                  f"choose from {controls} (join several with '+')")
    if job.input != "multisine" and len(job.effectors or controls) > 1:
        raise err(f"input '{job.input}' on {job.effectors or controls} at once moves them "
                  "together: their derivatives are not separable", f"{where}.input",
                  "use input = [\"multisine\"] (orthogonal multisines), or move one effector per "
                  f"design: effectors = {controls}")
    from ..core.registry import get_model
    from .experiment import default_band
    try:
        experiment_of(job, ac).check_noise_channels(get_model("full", ac).output_names)
        default_band(ac, job.duration, job.sample_rate)     # a band fits the record
        if job.input != "multisine":
            spec = planned_input(job.input, ac, ["x"], job.duration, job.sample_rate,
                                 job.amplitude_deg)
            u, _ = design_input(spec if len(controls) == 1 else spec["x"], 1.0 / job.sample_rate)
            need = np.shape(u)[0] / job.sample_rate
            if need > job.duration * (1 + 1e-9):
                raise InputError(f"duration {job.duration:g} s is shorter than the '{job.input}' "
                                 f"input ({need:g} s)", field="design.duration",
                                 fix=f"give durations >= {need:g} s")
    except InputError as exc:
        key = (exc.field or "design").partition(".")[2].split(".")[0] or "input"
        raise err(f"design {job.id.rsplit('_', 1)[0]}: {_bare(exc)}", f"{where}.{key}",
                  exc.fix or "correct the design") from None


def _models(d: DesignSection, ac: Any) -> dict[str, dict[str, Any]]:
    """The models a design predicts on ``ac`` with their options (defaults as ``predict``)."""
    from .experiment import default_models
    defaults = default_models(ac)
    names = d.models or list(defaults)
    return {n: dict(d.model_options.get(n, defaults.get(n, {}))) for n in names}


def _design_points(d: DesignSection, aircraft: Mapping[str, Any], start: int = 0
                   ) -> list[DesignJob]:
    """Every design of section ``d`` in a fixed order (aircraft, effectors, input, duration,
    sample rate, amplitude, noise)."""
    import json
    out: list[DesignJob] = []
    channels = list(d.noise_std)
    for lab in d.aircraft:
        ac = aircraft[lab]
        toml = ac.to_toml()
        models = _models(d, ac)
        for eff, kind, T, fs, amp, noise in itertools.product(
                d.effectors or [""], d.input, d.duration, d.sample_rate, d.amplitude_deg,
                itertools.product(*(d.noise_std[c] for c in channels))):
            effectors = [e for e in eff.split("+") if e]
            noise_std = dict(zip(channels, noise, strict=True))
            ident = {"design": d.label, "aircraft": lab, "aircraft_sha": _sha(toml),
                     "effectors": effectors, "input": kind, "duration": T, "sample_rate": fs,
                     "amplitude_deg": amp, "noise_std": noise_std, "models": models,
                     "estimators": d.estimators}
            h = _sha(json.dumps(ident, sort_keys=True, default=str))[:8]
            jid = "_".join(_slug(x) for x in (
                "design" if d.label == "design" else f"design-{d.label}", lab,
                "+".join(effectors) or "all", kind, f"T{T:g}", f"f{fs:g}", f"a{amp:g}")) + f"_{h}"
            out.append(DesignJob(
                id=jid, index=start + len(out), design=d.label, aircraft=lab,
                aircraft_source=getattr(ac, "source", "") or lab, aircraft_sha=_sha(toml),
                aircraft_toml=toml, effectors=effectors, input=kind, duration=T,
                sample_rate=fs, amplitude_deg=amp, noise_std=noise_std, models=models,
                estimators=list(d.estimators), target_std=dict(d.target_std)))
    return out


def count_designs(sections: Sequence[DesignSection]) -> int:
    """How many design jobs the (checked) sections define."""
    n = 0
    for d in sections:
        k = (len(d.aircraft) * max(1, len(d.effectors)) * len(d.input) * len(d.duration)
             * len(d.sample_rate) * len(d.amplitude_deg))
        for v in d.noise_std.values():
            k *= len(v)
        n += k
    return n


def expand_design_jobs(spec: StudySpec, start: int = 0) -> list[DesignJob]:
    """Every design job of ``spec`` (indices from ``start``)."""
    out: list[DesignJob] = []
    for d in spec.design:
        out += _design_points(d, spec.design_aircraft, start + len(out))
    return out


def study_jobs(spec: StudySpec) -> list[Any]:
    """Every job of a study: its fits (:func:`~aeframe.studies.jobs.expand_jobs`), then its
    designs."""
    fits: list[Any] = list(expand_jobs(spec))
    return fits + expand_design_jobs(spec, len(fits))


def is_design(job: Any) -> bool:
    return getattr(job, "kind", "") == "design"


# ---------------------------------------------------------------------------------------------
# running
# ---------------------------------------------------------------------------------------------
def run_design_job(job: DesignJob) -> dict[str, Any]:
    """Predict one design; the outcome as plain data (never raises for a failing design)."""
    from ..aero.aircraft import parse_aircraft
    from .design import predict
    t0 = time.perf_counter()
    base = {"job": job.record(), "kind": "design", "host": socket.gethostname(),
            "pid": os.getpid()}
    phase = "aircraft"
    try:
        ac = parse_aircraft(job.aircraft_toml, source=job.aircraft_source)
        phase = "experiment"
        exp = experiment_of(job, ac)
        phase = "predict"
        pred = predict(exp, job.models, estimators=job.estimators)
        doc = pred.to_dict()
        plan = {k: doc[k] for k in ("aircraft", "duration", "sample_rate", "effectors",
                                    "amplitude_deg", "input_rms_deg", "input_peak_deg",
                                    "noise_std")}
        return {**base, "status": "ok", "plan": plan, "rows": prediction_rows(job, pred),
                "elapsed": time.perf_counter() - t0}
    except BaseException as exc:   # noqa: BLE001 - a failing job is data, not a crash
        return failed_job(base, phase, exc, t0)


#: the goodness-of-fit adequacy check "would fire" when it rejects in more than half the flights
FIRE_POWER = 0.5


def prediction_rows(job: DesignJob, pred: Any) -> list[dict[str, Any]]:
    """One row per model x estimator x parameter of a prediction (columns DESIGN_COLUMNS)."""
    exp = pred.experiment
    noise = ";".join(f"{c}={exp.noise_for(c):g}" for c in pred.output_names)
    head = {"job_id": job.id, "design": job.design, "aircraft": job.aircraft,
            "effectors": "+".join(exp.effectors or []), "input": job.input,
            "duration": job.duration, "sample_rate": job.sample_rate,
            "amplitude_deg": job.amplitude_deg, "noise_std": noise}
    rows = []
    for est, models in pred.by_estimator.items():
        for label, mp in models.items():
            power = mp.detection_power
            for p in mp.names:
                target = job.target_std.get(p)
                rows.append({**head, "model": label, "estimator": est, "parameter": p,
                             "truth": mp.truth.get(p, math.nan), "estimate": mp.estimate[p],
                             "std": mp.std[p], "std_reported": mp.std_reported.get(p, math.nan),
                             "bias": mp.bias[p], "bias_over_std": mp.bias_over_std[p],
                             "moved": abs(mp.bias_over_std[p]) > 2,
                             "noncentrality": mp.noncentrality, "dof": mp.dof,
                             "detection_power": power,
                             "adequacy_fires": bool(power > FIRE_POWER),
                             "converged": mp.converged, "target_std": target,
                             "required_duration": (job.duration * (mp.std[p] / target) ** 2
                                                   if target else None)})
    return rows


# ---------------------------------------------------------------------------------------------
# the report's section
# ---------------------------------------------------------------------------------------------
def design_rows(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The rows of finished design records, in job order."""
    return [dict(r) for rec in records for r in rec.get("rows", [])]


def _name(row: Mapping[str, Any], vary: Sequence[str]) -> str:
    return ", ".join(f"{k}={row[k]:g}" if isinstance(row[k], float) else f"{k}={row[k]}"
                     for k in vary) or str(row["design"])


def design_summary(rows: Sequence[Mapping[str, Any]]) -> tuple[list[dict[str, Any]], list[str]]:
    """Per design x model x estimator: the largest ``|bias|/std`` (and its parameter), the detection
    power, whether the adequacy check would fire; and the report's findings (the design that
    minimizes / maximizes each simplified model's largest ``|bias|/std``, the shortest record that
    meets every target std)."""
    vary = [k for k in DESIGN_KEYS if len({r[k] for r in rows}) > 1]
    groups: dict[tuple, list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["job_id"], r["model"], r["estimator"]), []).append(r)
    summary = []
    for (_, model, est), g in groups.items():
        worst = max(g, key=lambda r: abs(float(r["bias_over_std"])))
        summary.append({"design_name": _name(g[0], vary), "model": model, "estimator": est,
                        "max_abs_bias_over_std": abs(float(worst["bias_over_std"])),
                        "worst_parameter": worst["parameter"],
                        "detection_power": g[0]["detection_power"],
                        "adequacy_fires": g[0]["adequacy_fires"],
                        "required_duration": max((float(r["required_duration"]) for r in g
                                                  if r.get("required_duration") is not None),
                                                 default=None)})
    findings = []
    for model, est in dict.fromkeys((s["model"], s["estimator"]) for s in summary):
        g = [s for s in summary if s["model"] == model and s["estimator"] == est]
        if len(g) > 1 and model != "full":
            lo = min(g, key=lambda s: s["max_abs_bias_over_std"])
            hi = max(g, key=lambda s: s["max_abs_bias_over_std"])
            findings.append(f"{model} / {est}: the largest |bias|/std is smallest with "
                            f"{lo['design_name']} ({lo['max_abs_bias_over_std']:.3g}, "
                            f"{lo['worst_parameter']}) and largest with {hi['design_name']} "
                            f"({hi['max_abs_bias_over_std']:.3g}, {hi['worst_parameter']}: the "
                            "design that shows the simplification best)")
        need = [s for s in g if s["required_duration"] is not None]
        if need:
            best = min(need, key=lambda s: s["required_duration"])
            findings.append(f"{model} / {est}: every target std is met by repeating the record "
                            f"of {best['design_name']} for {best['required_duration']:.3g} s "
                            "(the shortest over the designs; std ~ T^-1/2 for a record repeated "
                            "to length T)")
    return summary, findings
