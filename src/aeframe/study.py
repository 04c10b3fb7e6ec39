"""Comparative estimator studies: many data x model x estimator x replicate jobs from one TOML spec.

A study spec names aircraft (with an optional sweep of in-vacuo frequency scale factors), data
sources (with noise levels and a number of seeded replicates), estimation models and estimators,
all by their registry names. :func:`load_spec` validates the whole spec before anything runs;
:func:`expand_jobs` turns it into independent, deterministic :class:`Job` objects; :func:`run`
executes them on an :mod:`~aeframe.executors` executor (local processes, Dask, or in-process),
writes each job's result atomically under ``DIR/jobs/`` as it arrives, and resumes an interrupted
study from what is on disk. :mod:`aeframe.report` turns the results into tables, plots and
``DIR/report.html``.

The spec schema is one dataclass per section (:class:`StudySection`, :class:`AircraftSection`,
:class:`DataSection`, :class:`ModelSection`, :class:`EstimatorSection`); its field types, defaults
and descriptions drive both validation and the reference table in ``docs/studies.md``
(:func:`schema_markdown`).

Seeds
-----
A job's seeds derive from ``[study].seed`` and the job's identity, never from execution order, so
any executor, worker count or resume gives the same numbers. The *data* seed depends only on the
data label and the replicate number: every aircraft, frequency scale, noise level, model and
estimator sees the same underlying noise draw for a given replicate (common random numbers), so
differences between conditions are not masked by different noise realizations.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import inspect
import json
import math
import os
import re
import socket
import sys
import time
import tomllib
import traceback
import typing
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import MISSING, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from .errors import AeframeError, InputError, PluginError

SPEC_VERSION = 1


# =============================================================================================
# schema: one dataclass per section; annotations, defaults and ``doc`` metadata are the schema
# =============================================================================================
def _key(default: Any = MISSING, doc: str = "") -> Any:
    """A spec key: its default (``MISSING``: required) and its one-line meaning."""
    if isinstance(default, list | dict):
        return field(default_factory=lambda d=default: type(d)(d), metadata={"doc": doc})
    return field(default=default, metadata={"doc": doc})


@dataclass(kw_only=True)
class StudySection:
    """``[study]`` -- the study as a whole (optional table)."""

    name: str = _key("", "Study name shown in the report (default: the spec file's name).")
    description: str = _key("", "Free text shown at the top of the report.")
    seed: int = _key(0, "Study seed; every job's seeds derive from it and the job's identity.")
    replicates: int = _key(1, "Seeded noisy replicates per data source and noise level "
                              "(a `[[data]]` entry may override it).")
    interval: float = _key(0.9, "Probability content of the credible/confidence interval whose "
                                "coverage the report gives (0 < p < 1).")
    netcdf: bool = _key(True, "Also write each job's InferenceData as netCDF (`jobs/<id>.nc`).")
    netcdf_draws: int = _key(1000, "Draws stored per job for point estimators (their Gaussian "
                                   "approximation; 1000 draws ~ 0.1 MB per job).")


@dataclass(kw_only=True)
class AircraftSection:
    """``[[aircraft]]`` -- one aircraft per table (at least one; a single ``[aircraft]`` table is
    accepted too)."""

    source: str = _key(MISSING, "Built-in aircraft (`c2`, `c3`) or an aircraft TOML path, relative "
                                "to the spec file.")
    label: str = _key("", "Name in tables, plots and job ids (default: the aircraft's `name`).")
    frequency_scale: list[float] = _key([1.0], "Factors on every in-vacuo frequency: a "
                                                "flexibility sweep (factors < 1: more flexible).")


@dataclass(kw_only=True)
class DataSection:
    """``[[data]]`` -- a data source (optional; default: one noise-free `simulated-frequency`)."""

    source: str = _key("simulated-frequency", "Data-source plugin name "
                                              "(`aeframe plugins --kind datasource`).")
    label: str = _key("", "Name in tables and job ids (default: `source`).")
    noise: list[float] = _key([], "Noise levels (>= 0), one set of jobs each, passed to the data "
                                  "source as option `noise_option`; empty: the source's default.")
    noise_option: str = _key("noise_relative", "The data-source option that receives each noise "
                                               "level (`noise_relative`: fraction of RMS response).")
    replicates: int = _key(0, "Replicates per noise level (0: `[study].replicates`). A noise level "
                              "of exactly 0 runs once.")
    options: dict[str, Any] = _key({}, "Other options of the data source; `aircraft` and `seed` "
                                       "are set by the study.")


@dataclass(kw_only=True)
class ModelSection:
    """``[[models]]`` -- an estimation model (at least one)."""

    name: str = _key(MISSING, "Model plugin name (`full`, `truncated`, `residualized`, `rigid`, "
                              "...).")
    label: str = _key("", "Name in tables and job ids (default: `name`, plus `keep` if given, "
                          "e.g. `truncated[1,2]`).")
    options: dict[str, Any] = _key({}, "Model options (`keep`, `free`, `fixed`, `values`, `bounds`, "
                                       "`priors` as `{kind = \"normal\", mean = .., std = ..}`).")
    aircraft: list[str] = _key([], "Only for these aircraft labels (default: all).")


@dataclass(kw_only=True)
class EstimatorSection:
    """``[[estimators]]`` -- an estimator with its settings (at least one)."""

    name: str = _key(MISSING, "Estimator plugin name (`fd-mle`, `mcmc`, `ekf`, `ukf`, ...).")
    label: str = _key("", "Name in tables and job ids (default: `name`).")
    settings: dict[str, Any] = _key({}, "Estimator settings. Unless given here, a `seed` setting "
                                        "is derived per job and `progress` is set to false (if the "
                                        "estimator has them).")
    models: list[str] = _key([], "Only with these model labels (default: all).")
    data: list[str] = _key([], "Only on these data labels (default: all).")


#: top-level key -> (section class, is an array of tables, required)
SECTIONS: dict[str, tuple[type, bool, bool]] = {
    "study": (StudySection, False, False),
    "aircraft": (AircraftSection, True, True),
    "data": (DataSection, True, False),
    "models": (ModelSection, True, True),
    "estimators": (EstimatorSection, True, True),
}

_TYPE_WORDS = {int: "integer", float: "number", str: "string", bool: "boolean"}


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is list:
        (arg,) = typing.get_args(tp)
        return f"list of {_TYPE_WORDS[arg]}s (or one {_TYPE_WORDS[arg]})"
    if origin is dict:
        return "table"
    return _TYPE_WORDS[tp]


def _coerce(value: Any, tp: Any, err: Callable[[str, str], InputError]) -> Any:
    """Check ``value`` against annotation ``tp``; ints are accepted as numbers, a scalar as a
    one-element list."""
    origin = typing.get_origin(tp)
    if origin is list:
        (arg,) = typing.get_args(tp)
        items = value if isinstance(value, list) else [value]
        return [_coerce(v, arg, err) for v in items]
    if origin is dict:
        if not isinstance(value, dict):
            raise err(f"must be a table, got {type(value).__name__} {value!r}",
                      "write it as an inline table { key = value, ... }")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise err(f"must be true or false, got {value!r}", "write true or false (no quotes)")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise err(f"must be an integer, got {type(value).__name__} {value!r}",
                      "give a whole number without quotes")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise err(f"must be a number, got {type(value).__name__} {value!r}",
                      "give a number without quotes")
        if not math.isfinite(value):
            raise err(f"must be finite, got {value}", "give a finite number")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise err(f"must be a string, got {type(value).__name__} {value!r}", "quote it")
        return value
    raise TypeError(f"unsupported schema type {tp!r}")   # pragma: no cover - schema bug


def _parse_section(cls: type, doc: Any, where: str, source: str) -> Any:
    def err_at(key: str | None) -> Callable[[str, str], InputError]:
        fld = f"{where}.{key}" if key else where
        return lambda msg, fix: InputError(msg, source=source, field=fld, fix=fix)

    if not isinstance(doc, dict):
        raise err_at(None)(f"must be a table, got {type(doc).__name__}",
                           f"write it as [{where.split('[')[0]}]")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(doc) - set(fields))
    if unknown:
        import difflib
        close = difflib.get_close_matches(unknown[0], list(fields), n=1)
        hint = f"did you mean '{close[0]}'? " if close else ""
        raise err_at(unknown[0])(f"unknown key '{unknown[0]}'",
                                 f"{hint}valid keys in {where.split('[')[0]} are {sorted(fields)}")
    kwargs = {}
    for name, f in fields.items():
        if name not in doc:
            if f.default is MISSING and f.default_factory is MISSING:
                raise err_at(name)("missing required key",
                                   f"add {name} = ... ({f.metadata['doc']})")
            continue
        kwargs[name] = _coerce(doc[name], hints[name], err_at(name))
    return cls(**kwargs)


def schema_markdown() -> str:
    """The spec reference table (Markdown) generated from the section dataclasses."""
    out = []
    for key, (cls, array, required) in SECTIONS.items():
        head = f"[[{key}]]" if array else f"[{key}]"
        out.append(f"### `{head}`{' (required)' if required else ''}\n")
        text = " ".join(inspect.cleandoc(cls.__doc__ or "").split("--", 1)[-1].split())
        out.append(text[:1].upper() + text[1:].replace("``", "`") + "\n")
        out.append("| key | type | default | meaning |")
        out.append("|---|---|---|---|")
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.default is not MISSING:
                default = f"`{_toml_value(f.default)}`"
            elif f.default_factory is not MISSING:
                default = f"`{_toml_value(f.default_factory())}`"
            else:
                default = "**required**"
            out.append(f"| `{f.name}` | {_type_name(hints[f.name])} | {default} | "
                       f"{f.metadata['doc']} |")
        out.append("")
    return "\n".join(out)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return repr(v)


# =============================================================================================
# the validated spec
# =============================================================================================
@dataclass
class StudySpec:
    """A validated study spec (see :func:`load_spec`)."""

    study: StudySection
    aircraft: list[AircraftSection]
    data: list[DataSection]
    models: list[ModelSection]
    estimators: list[EstimatorSection]
    source: str = "<spec>"
    text: str = ""
    #: aircraft label -> aeframe.Aircraft (resolved, unscaled)
    resolved_aircraft: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def name(self) -> str:
        return self.study.name


def load_spec(path: str | Path) -> StudySpec:
    """Read and validate a study spec TOML file.

    Raises
    ------
    InputError
        Anything wrong with the spec, before any job runs; the message names the file, the key
        (e.g. ``models[2].options.keep``) and the fix.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("no such study spec", source=str(path),
                         fix="give the path of a study TOML file (see docs/studies.md)")
    text = p.read_text("utf-8")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML ({exc})", source=str(p),
                         fix="correct the TOML syntax at the reported line") from None
    return parse_spec(doc, source=str(p), base_dir=p.parent, text=text, default_name=p.stem)


def parse_spec(doc: Mapping[str, Any], *, source: str = "<spec>", base_dir: str | Path = ".",
               text: str = "", default_name: str = "study",
               aircraft_objects: Mapping[str, Any] | None = None) -> StudySpec:
    """Validate a spec given as a parsed TOML document (see :func:`load_spec`).

    ``aircraft_objects`` maps ``source`` strings to ready :class:`~aeframe.Aircraft` objects
    (programmatic use, e.g. by :mod:`aeframe.criterion`).
    """
    from .registry import REGISTRY
    base = Path(base_dir)

    def err(msg: str, fld: str, fix: str) -> InputError:
        return InputError(msg, source=source, field=fld, fix=fix)

    if not isinstance(doc, Mapping):
        raise err("a study spec is a TOML document", "<top>", "see docs/studies.md")
    unknown = sorted(set(doc) - set(SECTIONS))
    if unknown:
        import difflib
        close = difflib.get_close_matches(unknown[0], list(SECTIONS), n=1)
        raise err(f"unknown top-level key '{unknown[0]}'", unknown[0],
                  (f"did you mean '{close[0]}'? " if close else "")
                  + f"the sections are {list(SECTIONS)}")
    parsed: dict[str, Any] = {}
    for key, (cls, array, required) in SECTIONS.items():
        raw = doc.get(key)
        if raw is None:
            if required:
                raise err("missing section", key, f"add at least one [[{key}]] table")
            parsed[key] = [] if array else cls()
            continue
        if not array:
            parsed[key] = _parse_section(cls, raw, key, source)
            continue
        if isinstance(raw, dict):
            raw = [raw]
        if not isinstance(raw, list) or not raw:
            raise err("must be a non-empty array of tables", key, f"write each entry as [[{key}]]")
        parsed[key] = [_parse_section(cls, r, f"{key}[{i}]", source)
                       for i, r in enumerate(raw, start=1)]
    st: StudySection = parsed["study"]
    st.name = st.name or default_name
    if st.replicates < 1:
        raise err(f"must be >= 1, got {st.replicates}", "study.replicates",
                  "give the number of noisy replicates, e.g. 100")
    if st.netcdf_draws < 16:
        raise err(f"must be >= 16, got {st.netcdf_draws}", "study.netcdf_draws",
                  "e.g. netcdf_draws = 1000, or netcdf = false for no netCDF files")
    if not 0.0 < st.interval < 1.0:
        raise err(f"must lie in (0, 1), got {st.interval}", "study.interval", "e.g. interval = 0.9")
    if not parsed["data"]:
        parsed["data"] = [DataSection()]

    # -- aircraft -----------------------------------------------------------------------------
    from .aircraft import load_aircraft
    resolved: dict[str, Any] = {}
    for i, a in enumerate(parsed["aircraft"], start=1):
        where = f"aircraft[{i}]"
        if aircraft_objects and a.source in aircraft_objects:
            ac = aircraft_objects[a.source]
        else:
            src = a.source
            cand = base / src
            if not Path(src).is_absolute() and cand.exists():
                src = str(cand)
            try:
                ac = load_aircraft(src)
            except AeframeError as exc:
                raise err(f"cannot load aircraft '{a.source}': {exc}", f"{where}.source",
                          "give c2, c3 or the path of an aircraft TOML file (relative to the "
                          "spec file)") from None
            a.source = src
        a.label = a.label or ac.name
        if not a.frequency_scale:
            raise err("is empty", f"{where}.frequency_scale", "give at least one factor, e.g. [1.0]")
        for s in a.frequency_scale:
            if not s > 0:
                raise err(f"scale factor {s} is not > 0", f"{where}.frequency_scale",
                          "give positive factors on the in-vacuo frequencies")
        _no_duplicates(a.frequency_scale, f"{where}.frequency_scale", err)
        if ac.n_modes:
            import numpy as np
            for s in a.frequency_scale:
                if not np.all(ac.with_frequency_scale(s).flexibility_index() > 0):
                    raise err(f"at scale {s} a mode diverges statically "
                              "(2 M omega^2/(rho u^2 S c) <= C_eta_ii)", f"{where}.frequency_scale",
                              "use larger scale factors")
        resolved[a.label] = ac
    _unique_labels([a.label for a in parsed["aircraft"]], "aircraft", err)

    # -- data sources ----------------------------------------------------------------------------
    for i, d in enumerate(parsed["data"], start=1):
        where = f"data[{i}]"
        cls = _plugin(REGISTRY, "datasource", d.source, f"{where}.source", err)
        params = _init_params(cls)
        d.label = d.label or d.source
        for reserved, why in (("aircraft", "[[aircraft]]"), ("seed", "[study].seed")):
            if reserved in d.options:
                raise err(f"'{reserved}' is set by the study (from {why})",
                          f"{where}.options.{reserved}", f"remove it; set {why} instead")
        if d.noise and d.noise_option in d.options:
            raise err(f"'{d.noise_option}' is also given as 'noise'", f"{where}.options."
                      f"{d.noise_option}", "give the noise levels only as noise = [...]")
        if params is not None:
            bad = sorted(set(d.options) - params)
            if bad:
                raise err(f"data source '{d.source}' has no option '{bad[0]}'",
                          f"{where}.options.{bad[0]}", f"valid options are {sorted(params)}")
            if d.noise and d.noise_option not in params:
                raise err(f"data source '{d.source}' has no option '{d.noise_option}' to take the "
                          "noise levels", f"{where}.noise_option",
                          f"name one of its noise options: {sorted(p for p in params if 'noise' in p)}"
                          " (or drop noise)")
        for lvl in d.noise:
            if lvl < 0:
                raise err(f"noise level {lvl} is negative", f"{where}.noise",
                          "give levels >= 0 (e.g. 0.05 for 5 % of the RMS response)")
        _no_duplicates(d.noise, f"{where}.noise", err)
        if d.replicates < 0:
            raise err(f"must be >= 0, got {d.replicates}", f"{where}.replicates",
                      "give a number of replicates, or 0 for [study].replicates")
        reps = d.replicates or st.replicates
        noisy = any(lvl > 0 for lvl in d.noise) or not d.noise
        if reps > 1 and noisy and params is not None and "seed" not in params:
            raise err(f"data source '{d.source}' takes no seed, so its {reps} replicates would be "
                      "identical", f"{where}.replicates", "set replicates = 1 for this source")
        for k, v in list(d.options.items()):
            if k == "path" and isinstance(v, str) and not Path(v).is_absolute():
                d.options[k] = str(base / v)
        try:
            _instantiate(REGISTRY, "datasource", d.source, _data_options(d, params, None, None,
                                                                         0, None))
        except AeframeError as exc:
            raise err(str(exc), f"{where}.options", "correct the data-source options") from None
    _unique_labels([d.label for d in parsed["data"]], "data", err)

    # -- models ----------------------------------------------------------------------------------
    for i, m in enumerate(parsed["models"], start=1):
        where = f"models[{i}]"
        _plugin(REGISTRY, "model", m.name, f"{where}.name", err)
        if not m.label:
            keep = m.options.get("keep")
            m.label = m.name + (f"[{','.join(str(k) for k in keep)}]" if isinstance(keep, list)
                                else "")
        for lab in m.aircraft:
            if lab not in resolved:
                raise err(f"no aircraft labelled '{lab}'", f"{where}.aircraft",
                          f"use labels of [[aircraft]]: {sorted(resolved)}")
        for lab in (m.aircraft or list(resolved)):
            try:
                _build_model(m.name, resolved[lab], m.options)
            except AeframeError as exc:
                raise err(f"model '{m.name}' rejects its options on aircraft '{lab}': {exc}",
                          f"{where}.options", "correct the model options") from None
    _unique_labels([m.label for m in parsed["models"]], "models", err)

    # -- estimators ------------------------------------------------------------------------------
    model_labels = [m.label for m in parsed["models"]]
    data_labels = [d.label for d in parsed["data"]]
    for i, e in enumerate(parsed["estimators"], start=1):
        where = f"estimators[{i}]"
        cls = _plugin(REGISTRY, "estimator", e.name, f"{where}.name", err)
        e.label = e.label or e.name
        try:
            _instantiate(REGISTRY, "estimator", e.name, e.settings)
        except AeframeError as exc:
            raise err(f"estimator '{e.name}': {exc}", f"{where}.settings",
                      f"valid settings are {sorted(_init_params(cls) or [])}") from None
        for key, labels, pool in (("models", e.models, model_labels),
                                  ("data", e.data, data_labels)):
            for lab in labels:
                if lab not in pool:
                    raise err(f"no {key} entry labelled '{lab}'", f"{where}.{key}",
                              f"use labels of [[{key}]]: {pool}")
    _unique_labels([e.label for e in parsed["estimators"]], "estimators", err)

    spec = StudySpec(study=st, aircraft=parsed["aircraft"], data=parsed["data"],
                     models=parsed["models"], estimators=parsed["estimators"], source=source,
                     text=text, resolved_aircraft=resolved)
    if not expand_jobs(spec):
        raise err("the spec defines no job (every estimator is restricted away from every model "
                  "or data source)", "estimators", "loosen the models/data/aircraft restrictions")
    return spec


def _no_duplicates(values: Sequence[float], fld: str, err) -> None:
    if len(set(values)) != len(values):
        raise err(f"lists a value twice: {values}", fld, "list each value once")


def _unique_labels(labels: Sequence[str], section: str, err) -> None:
    seen: set[str] = set()
    for i, lab in enumerate(labels, start=1):
        if lab in seen:
            raise err(f"label '{lab}' is used twice", f"{section}[{i}].label",
                      "give each entry its own label = \"...\"")
        seen.add(lab)


def _plugin(registry, kind: str, name: str, fld: str, err) -> type:
    try:
        return registry.get(kind, name)
    except PluginError as exc:
        raise err(str(exc), fld, f"use a registered {kind} name (aeframe plugins --kind {kind})") \
            from None


def _init_params(cls: type) -> set[str] | None:
    """Keyword names ``cls(...)`` accepts, or ``None`` if it takes ``**kwargs``."""
    sig = inspect.signature(cls)
    if any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
        return None
    return {p.name for p in sig.parameters.values()
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}


def _instantiate(registry, kind: str, name: str, options: Mapping[str, Any]) -> Any:
    return registry.create(kind, name, **options)


def _build_model(name: str, aircraft: Any, options: Mapping[str, Any]) -> Any:
    from .priors import prior_from_dict
    from .registry import get_model
    opts = dict(options)
    if "priors" in opts:
        pri = opts["priors"]
        if not isinstance(pri, dict):
            raise InputError("priors must be a table {name = {kind = ..., ...}}", field="priors",
                             fix="e.g. priors = { Cz_alpha = { kind = \"normal\", mean = -2.9, "
                                 "std = 0.5 } }")
        opts["priors"] = {k: (prior_from_dict(v, where=f"priors.{k}") if isinstance(v, dict) else v)
                          for k, v in pri.items()}
    if "bounds" in opts and isinstance(opts["bounds"], dict):
        opts["bounds"] = {k: tuple(v) for k, v in opts["bounds"].items()}
    return get_model(name, aircraft, **opts)


def _data_options(d: DataSection, params: set[str] | None, aircraft: Any, noise: float | None,
                  replicate: int, seed: int | None) -> dict[str, Any]:
    opts = dict(d.options)
    accepts = (lambda k: True) if params is None else (lambda k: k in params)
    if aircraft is not None and accepts("aircraft"):
        opts["aircraft"] = aircraft
    if seed is not None and accepts("seed"):
        opts["seed"] = seed
    if noise is not None:
        opts[d.noise_option] = noise
    return opts


# =============================================================================================
# jobs
# =============================================================================================
def derive_seed(*parts: Any) -> int:
    """A 63-bit seed from a study seed and a job's identity (stable across processes and runs)."""
    blob = json.dumps(parts, sort_keys=True, default=str).encode()
    return int.from_bytes(hashlib.sha256(blob).digest()[:8], "big") >> 1


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+=-]+", "-", str(s)).strip("-") or "x"


@dataclass
class Job:
    """One independent unit of a study: one data realization, one model, one estimator.

    Everything a worker needs is in the job (the aircraft travels as TOML text), so a job runs
    the same on any machine.
    """

    id: str
    index: int
    aircraft: str
    aircraft_source: str
    aircraft_toml: str
    scale: float
    data: str
    data_source: str
    data_options: dict[str, Any]
    noise_option: str | None
    noise: float | None
    replicate: int
    data_seed: int
    model: str
    model_name: str
    model_options: dict[str, Any]
    estimator: str
    estimator_name: str
    estimator_settings: dict[str, Any]
    estimator_seed: int | None
    interval: float = 0.9
    netcdf: bool = True
    netcdf_draws: int = 1000

    def record(self) -> dict[str, Any]:
        """The job's identity as plain data (for JSON records and the manifest)."""
        d = dataclasses.asdict(self)
        d.pop("aircraft_toml")
        return d


def expand_jobs(spec: StudySpec) -> list[Job]:
    """Every job of ``spec``, in a fixed order (aircraft, scale, data, noise, replicate, model,
    estimator)."""
    from .registry import REGISTRY
    st = spec.study
    jobs: list[Job] = []
    est_params = {e.label: _init_params(REGISTRY.get("estimator", e.name)) or set()
                  for e in spec.estimators}
    takes_seed = {e.label: "seed" in est_params[e.label] and "seed" not in e.settings
                  for e in spec.estimators}
    # the study shows one progress bar; an estimator's own bars would interleave with it
    quiet = {e.label: {"progress": False} if "progress" in est_params[e.label]
             and "progress" not in e.settings else {} for e in spec.estimators}
    for a in spec.aircraft:
        base_ac = spec.resolved_aircraft[a.label]
        toml = base_ac.to_toml()
        for scale in a.frequency_scale:
            ac_toml = toml if scale == 1.0 else base_ac.with_frequency_scale(scale).to_toml()
            for d in spec.data:
                levels: list[float | None] = list(d.noise) if d.noise else [None]
                for lvl in levels:
                    n_rep = 1 if lvl == 0.0 else (d.replicates or st.replicates)
                    for rep in range(n_rep):
                        data_seed = derive_seed(st.seed, "data", d.label, rep)
                        for m in spec.models:
                            if m.aircraft and a.label not in m.aircraft:
                                continue
                            for e in spec.estimators:
                                if (e.models and m.label not in e.models) or \
                                        (e.data and d.label not in e.data):
                                    continue
                                ident = {"aircraft": a.label, "aircraft_sha": _sha(toml),
                                         "scale": scale, "data": d.label, "source": d.source,
                                         "options": d.options, "noise_option": d.noise_option,
                                         "noise": lvl, "replicate": rep, "model": m.label,
                                         "model_name": m.name, "model_options": m.options,
                                         "estimator": e.label, "estimator_name": e.name,
                                         "settings": e.settings, "seed": st.seed,
                                         "interval": st.interval}
                                h = _sha(json.dumps(ident, sort_keys=True, default=str))[:10]
                                est_seed = (derive_seed(st.seed, "estimator", h)
                                            if takes_seed[e.label] else None)
                                noise_txt = "default" if lvl is None else f"{lvl:g}"
                                jid = "_".join(_slug(x) for x in (
                                    a.label, f"s{scale:g}", d.label, f"n{noise_txt}", f"r{rep:03d}",
                                    m.label, e.label)) + f"_{h[:8]}"
                                jobs.append(Job(
                                    id=jid, index=len(jobs), aircraft=a.label,
                                    aircraft_source=a.source, aircraft_toml=ac_toml, scale=scale,
                                    data=d.label, data_source=d.source, data_options=dict(d.options),
                                    noise_option=d.noise_option if lvl is not None else None,
                                    noise=lvl, replicate=rep, data_seed=data_seed, model=m.label,
                                    model_name=m.name, model_options=dict(m.options),
                                    estimator=e.label, estimator_name=e.name,
                                    estimator_settings={**e.settings, **quiet[e.label]},
                                    estimator_seed=est_seed,
                                    interval=st.interval, netcdf=st.netcdf,
                                    netcdf_draws=st.netcdf_draws))
    return jobs


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


# =============================================================================================
# running one job (in a worker)
# =============================================================================================
_AIRCRAFT_CACHE: dict[str, Any] = {}


def _aircraft_from_toml(text: str, source: str) -> Any:
    key = _sha(text)
    if key not in _AIRCRAFT_CACHE:
        from .aircraft import parse_aircraft
        if len(_AIRCRAFT_CACHE) > 64:
            _AIRCRAFT_CACHE.clear()
        _AIRCRAFT_CACHE[key] = parse_aircraft(text, source=source)
    return _AIRCRAFT_CACHE[key]


def run_job(job: Job) -> dict[str, Any]:
    """Run one job and return its outcome as plain data; never raises for a failing job.

    The outcome holds ``status`` (``"ok"`` or ``"error"``), the job's record, the estimator's
    JSON summary, the true values, the Eq. (4) prediction, the flexibility index of every mode,
    the interval bounds, the warnings, and the netCDF bytes of the InferenceData (when wanted
    and available). A failure carries the phase it happened in and the full traceback.
    """
    import numpy as np

    from .aeroelastic import equivalent_derivatives
    from .registry import REGISTRY, get_datasource, get_estimator

    t0 = time.perf_counter()
    phase = "aircraft"
    base = {"job": job.record(), "host": socket.gethostname(), "pid": os.getpid()}
    try:
        ac = _aircraft_from_toml(job.aircraft_toml, f"{job.aircraft_source} x{job.scale:g}")
        phase = "data"
        d = DataSection(source=job.data_source, label=job.data, noise_option=job.noise_option
                        or "noise_relative", options=job.data_options)
        params = _init_params(REGISTRY.get("datasource", job.data_source))
        data = get_datasource(job.data_source, **_data_options(
            d, params, ac, job.noise, job.replicate, job.data_seed)).load()
        phase = "model"
        model = _build_model(job.model_name, ac, job.model_options)
        phase = "estimator"
        settings = dict(job.estimator_settings)
        if job.estimator_seed is not None:
            settings["seed"] = job.estimator_seed
        est = get_estimator(job.estimator_name, **settings)
        phase = "fit"
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = est.fit(model, data)
        phase = "summary"
        names = list(result.parameter_names)
        quantities = ac.quantities()
        true_meta = (getattr(data, "metadata", None) or {}).get("true_values", {}) or {}
        truth = {n: float(true_meta.get(n, quantities[n][0] if n in quantities else math.nan))
                 for n in names}
        eq4 = equivalent_derivatives(ac) if ac.n_modes else dict(ac.derivatives)
        interval, method = _intervals(result, job.interval)
        dyn = getattr(model, "dynamic_modes", None)
        res_modes = getattr(model, "residualized_modes", None)
        out = {**base, "status": "ok", "result": result.to_dict(), "truth": truth,
               "eq4": {n: eq4[n] for n in names if n in eq4},
               # Eq. (4) predicts the estimates of a model that drops every mode
               "eq4_applies": bool(dyn is not None and not dyn and not res_modes and ac.n_modes),
               "flexibility": np.asarray(ac.flexibility_index()).tolist() if ac.n_modes else [],
               "interval": interval, "interval_method": method,
               "warnings": sorted({str(w.message) for w in caught}),
               "netcdf_bytes": None, "netcdf_note": ""}
        if job.netcdf:
            phase = "netcdf"
            out["netcdf_bytes"], out["netcdf_note"] = _netcdf_bytes(
                result, truth, out["eq4"], derive_seed(job.id, "netcdf"), job.netcdf_draws)
        out["elapsed"] = time.perf_counter() - t0
        return out
    except BaseException as exc:   # noqa: BLE001 - a failing job is data, not a crash
        if isinstance(exc, KeyboardInterrupt | SystemExit):
            raise
        return {**base, "status": "error", "phase": phase, "error_type": type(exc).__name__,
                "message": str(exc), "traceback": traceback.format_exc(),
                "elapsed": time.perf_counter() - t0}


def _intervals(result: Any, p: float) -> tuple[dict[str, list[float]], str]:
    """Equal-tailed ``p`` intervals: sample quantiles if the result carries posterior samples,
    else the Gaussian ``theta +- z sigma``."""
    import numpy as np
    lo_q, hi_q = (1 - p) / 2, (1 + p) / 2
    names = list(result.parameter_names)
    if getattr(result, "idata", None) is not None:
        from .inference import posterior_draws
        draws = posterior_draws(result.idata, names)
        return ({n: [float(np.quantile(draws[n], lo_q)), float(np.quantile(draws[n], hi_q))]
                 for n in names}, "samples")
    from statistics import NormalDist
    z = NormalDist().inv_cdf(hi_q)
    return ({n: [result.estimates[n] - z * result.std[n], result.estimates[n] + z * result.std[n]]
             for n in names}, "gaussian")


def _netcdf_bytes(result: Any, truth: Mapping[str, float], eq4: Mapping[str, float], seed: int,
                  draws: int) -> tuple[bytes | None, str]:
    """The result's InferenceData as netCDF bytes (or ``None`` and the reason).

    Point estimators get the Gaussian approximation as ``draws`` seeded draws (4 chains); the
    pointwise log-likelihood and predictive groups are left out on purpose (they would make each
    file tens of MB; refit a single job with :mod:`aeframe.inference` when they are wanted).
    """
    import importlib.util
    import tempfile
    if importlib.util.find_spec("aeframe.inference") is None:
        return None, "aeframe.inference is not available: netCDF not written"
    from .inference import result_to_inference_data, save_netcdf
    if getattr(result, "idata", None) is not None:
        idata = result.idata
    else:
        idata = result_to_inference_data(result, n_chains=4, n_draws=max(4, draws // 4),
                                         seed=seed, true_values=dict(truth),
                                         eq4_prediction=dict(eq4))
    with tempfile.TemporaryDirectory() as tmp:
        path = save_netcdf(idata, Path(tmp) / "result.nc")
        return path.read_bytes(), ""


# =============================================================================================
# running a study (in the client)
# =============================================================================================
@dataclass
class StudyRun:
    """What :func:`run` did."""

    out_dir: Path
    n_jobs: int
    n_done_before: int
    n_run: int
    n_ok: int
    n_failed: int
    n_remaining: int
    executor: str
    elapsed: float
    report: Path | None = None
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        line = (f"{self.n_jobs} jobs: {self.n_done_before} already done, {self.n_run} run now "
                f"({self.n_ok} ok, {self.n_failed} failed), {self.n_remaining} left; "
                f"{self.executor}; {self.elapsed:.1f} s")
        return "\n".join([line, *self.notes])


def job_paths(out_dir: Path, job_id: str) -> dict[str, Path]:
    j = Path(out_dir) / "jobs"
    return {"json": j / f"{job_id}.json", "nc": j / f"{job_id}.nc",
            "error": j / f"{job_id}.error.json"}


def is_complete(out_dir: Path, job: Job) -> bool:
    """Whether ``job``'s result is on disk and whole (JSON parses, names the job, netCDF present
    if the record says one was written)."""
    p = job_paths(out_dir, job.id)
    try:
        rec = json.loads(p["json"].read_text("utf-8"))
    except (OSError, ValueError):
        return False
    if rec.get("status") != "ok" or rec.get("job", {}).get("id") != job.id:
        return False
    nc = rec.get("netcdf")
    return not nc or (p["nc"].is_file() and p["nc"].stat().st_size > 0)


def _write_outcome(out_dir: Path, job: Job, outcome: Any) -> dict[str, Any]:
    from .io import atomic_write_bytes, atomic_write_json
    p = job_paths(out_dir, job.id)
    if isinstance(outcome, BaseException):      # the worker itself died (or Dask lost it)
        outcome = {"job": job.record(), "status": "error", "phase": "executor",
                   "error_type": type(outcome).__name__, "message": str(outcome),
                   "traceback": "".join(traceback.format_exception(outcome))}
    if outcome.get("status") == "ok":
        nc = outcome.pop("netcdf_bytes", None)
        outcome["netcdf"] = None
        if nc:
            atomic_write_bytes(p["nc"], nc)       # the netCDF first: the JSON marks completion
            outcome["netcdf"] = p["nc"].name
        outcome["written"] = _now()
        atomic_write_json(p["json"], outcome)
        if p["error"].exists():
            p["error"].unlink()
    else:
        outcome["written"] = _now()
        atomic_write_json(p["error"], outcome)
    return outcome


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def _log(out_dir: Path, entry: dict[str, Any]) -> None:
    with (Path(out_dir) / "run_log.jsonl").open("a", encoding="utf-8") as fh:
        fh.write(json.dumps({"time": _now(), **entry}) + "\n")


def read_run_log(out_dir: str | Path) -> list[dict[str, Any]]:
    """Entries of ``DIR/run_log.jsonl`` (one per run start, finished job and run end)."""
    p = Path(out_dir) / "run_log.jsonl"
    if not p.exists():
        return []
    return [json.loads(line) for line in p.read_text("utf-8").splitlines() if line.strip()]


def run(spec: StudySpec, out_dir: str | Path, executor: Any = None, *, resume: bool = False,
        max_jobs: int | None = None, progress: bool = True, report: bool = True,
        figures: bool = True) -> StudyRun:
    """Run (or resume) a study and write its results and report under ``out_dir``.

    Parameters
    ----------
    spec
        A validated spec (:func:`load_spec`).
    out_dir
        Output directory: ``spec.toml`` (copy), ``jobs.json`` (manifest), ``jobs/<id>.json`` and
        ``.nc`` per finished job, ``jobs/<id>.error.json`` per failed job, ``run_log.jsonl``, and
        the report files (:func:`aeframe.report.write_report`).
    executor
        An :class:`~aeframe.executors.Executor` (default: a local process pool). It is closed on
        return.
    resume
        Continue a study in ``out_dir``: jobs whose results are complete are skipped; failed and
        missing jobs run. Without it, ``out_dir`` must not hold results yet.
    max_jobs
        Run at most this many of the pending jobs (the rest stay pending for a later ``resume``).
    progress
        Show a tqdm progress bar.
    report
        Write the tables and ``report.html`` at the end.
    figures
        Include the plots in the report.
    """
    from .executors import LocalExecutor
    from .io import atomic_write_json, atomic_write_text

    out = Path(out_dir)
    jobs = expand_jobs(spec)
    jobs_dir = out / "jobs"
    if jobs_dir.exists() and any(jobs_dir.iterdir()) and not resume:
        raise InputError(f"{out} already holds study results", field="--out",
                         fix="pass --resume to continue that study, or choose a new directory")
    if max_jobs is not None and (isinstance(max_jobs, bool) or not isinstance(max_jobs, int)
                                 or max_jobs < 0):
        raise InputError(f"max_jobs must be a non-negative integer, got {max_jobs!r}",
                         field="--max-jobs", fix="e.g. --max-jobs 100")
    done = {j.id for j in jobs if is_complete(out, j)} if resume else set()
    pending = [j for j in jobs if j.id not in done]
    todo = pending if max_jobs is None else pending[:max_jobs]
    ex = executor if executor is not None else LocalExecutor()
    if todo:
        try:
            ex.start()           # before anything is written: a bad scheduler address fails here
        except BaseException:
            ex.close()
            raise
    jobs_dir.mkdir(parents=True, exist_ok=True)
    for tmp in jobs_dir.glob(".*.tmp"):      # left by a run killed while writing
        tmp.unlink(missing_ok=True)
    if spec.text:
        atomic_write_text(out / "spec.toml", spec.text)
    atomic_write_json(out / "jobs.json", {"study": spec.study.name, "source": spec.source,
                                          "version": SPEC_VERSION,
                                          "jobs": [j.record() for j in jobs]})
    run_id = _sha(f"{_now()}-{os.getpid()}")[:8]
    _log(out, {"event": "start", "run": run_id, "jobs": len(jobs), "done": len(done),
               "to_run": len(todo), "executor": ex.describe()})
    t0 = time.perf_counter()
    n_ok = n_failed = 0
    bar = None
    if progress and todo:
        from tqdm.auto import tqdm
        bar = tqdm(total=len(todo), desc=spec.study.name, unit="job", dynamic_ncols=True)
    try:
        if todo:
            for i, outcome in ex.imap_unordered(run_job, todo):
                job = todo[i]
                rec = _write_outcome(out, job, outcome)
                ok = rec.get("status") == "ok"
                n_ok += ok
                n_failed += not ok
                _log(out, {"event": "job", "run": run_id, "id": job.id,
                           "status": rec.get("status"), "elapsed": rec.get("elapsed")})
                if bar is not None:
                    bar.update(1)
                    if n_failed:
                        bar.set_postfix(failed=n_failed)
    except KeyboardInterrupt:
        _log(out, {"event": "interrupted", "run": run_id, "ok": n_ok, "failed": n_failed})
        raise
    finally:
        if bar is not None:
            bar.close()
        ex.close()
    elapsed = time.perf_counter() - t0
    remaining = len(pending) - len(todo) + n_failed
    _log(out, {"event": "end", "run": run_id, "ok": n_ok, "failed": n_failed,
               "remaining": remaining, "elapsed": elapsed})
    res = StudyRun(out_dir=out, n_jobs=len(jobs), n_done_before=len(done), n_run=len(todo),
                   n_ok=n_ok, n_failed=n_failed, n_remaining=remaining, executor=ex.describe(),
                   elapsed=elapsed)
    if report:
        from .report import write_report
        rep = write_report(out, jobs, spec, figures=figures)
        res.report = rep.html
        res.notes += rep.notes
    return res


def execute(jobs: Sequence[Job], executor: Any = None) -> list[dict[str, Any]]:
    """Run ``jobs`` without writing files; outcomes in job order (used by the criterion)."""
    from .executors import SerialExecutor
    ex = executor if executor is not None else SerialExecutor()
    outcomes: list[dict[str, Any] | None] = [None] * len(jobs)
    try:
        for i, oc in ex.imap_unordered(run_job, list(jobs)):
            if isinstance(oc, BaseException):
                oc = {"job": jobs[i].record(), "status": "error", "phase": "executor",
                      "error_type": type(oc).__name__, "message": str(oc), "traceback": ""}
            oc.pop("netcdf_bytes", None)
            outcomes[i] = oc
    finally:
        if executor is None:
            ex.close()
    return outcomes   # type: ignore[return-value]


# =============================================================================================
# command line
# =============================================================================================
def add_arguments_study(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="study spec TOML (format: docs/studies.md)")
    p.add_argument("--out", required=False, help="output directory (required unless --check)")
    p.add_argument("--executor", choices=["local", "dask", "serial"], default="local",
                   help="local process pool (default), Dask distributed, or in-process")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes (local) or LocalCluster workers (dask); default: cores")
    p.add_argument("--scheduler", default=None,
                   help="Dask scheduler address tcp://host:port (default: start a LocalCluster)")
    p.add_argument("--resume", action="store_true",
                   help="continue the study in --out, skipping finished jobs")
    p.add_argument("--max-jobs", type=int, default=None,
                   help="run at most this many pending jobs now (resume later for the rest)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--check", action="store_true",
                   help="validate the spec and list the job counts, run nothing")
    p.add_argument("--report-only", action="store_true",
                   help="rebuild tables, plots and report.html from the results in --out")


def run_study(args: argparse.Namespace) -> int:
    spec = load_spec(args.spec)
    jobs = expand_jobs(spec)
    if args.check:
        print(describe_jobs(spec, jobs))
        return 0
    if not args.out:
        raise InputError("no output directory", field="--out", fix="add --out DIR")
    if args.report_only:
        from .report import write_report
        rep = write_report(Path(args.out), jobs, spec)
        print("\n".join([f"report: {rep.html}", *rep.notes]))
        return 0
    from .executors import make_executor
    ex = make_executor(args.executor, workers=args.workers, scheduler=args.scheduler)
    try:
        res = run(spec, args.out, ex, resume=args.resume, max_jobs=args.max_jobs,
                  progress=not args.no_progress)
    except KeyboardInterrupt:
        print(f"\ninterrupted; finished jobs are saved. Continue with: aeframe study {args.spec} "
              f"--out {args.out} --resume", file=sys.stderr)
        return 130
    print(res.summary())
    if res.report:
        print(f"report: {res.report}")
    if res.n_failed:
        print(f"{res.n_failed} job(s) failed; tracebacks in {Path(args.out) / 'jobs'}/*.error.json",
              file=sys.stderr)
    return 0 if res.n_failed == 0 else 1


def describe_jobs(spec: StudySpec, jobs: Sequence[Job]) -> str:
    """One line per aircraft/data/model/estimator dimension and the job count."""
    from collections import Counter
    lines = [f"study '{spec.study.name}' ({spec.source}): {len(jobs)} jobs"]
    for key in ("aircraft", "scale", "data", "noise", "model", "estimator"):
        c = Counter(getattr(j, key) for j in jobs)
        lines.append(f"  {key:<10} " + ", ".join(f"{k} ({v})" for k, v in c.items()))
    return "\n".join(lines)


__all__ = [
    "StudySection", "AircraftSection", "DataSection", "ModelSection", "EstimatorSection",
    "StudySpec", "Job", "StudyRun", "load_spec", "parse_spec", "expand_jobs", "run", "run_job",
    "execute", "derive_seed", "schema_markdown", "is_complete", "read_run_log",
]
