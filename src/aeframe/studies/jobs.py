"""Job expansion and seeds: a validated spec becomes independent, deterministic jobs.

A job's seeds derive from ``[study].seed`` and the job's identity, never from execution order
(see :mod:`aeframe.studies.spec`); it reads the spec's schema (:mod:`aeframe.studies.schema`),
never the parser, which imports it."""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .schema import StudySpec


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
    from ..core.registry import REGISTRY
    st = spec.study
    jobs: list[Job] = []
    est_params = {e.label: init_params(REGISTRY.get("estimator", e.name)) or set()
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


def describe_jobs(spec: StudySpec, jobs: Sequence[Job]) -> str:
    """One line per aircraft/data/model/estimator dimension and the job count."""
    from collections import Counter
    lines = [f"study '{spec.study.name}' ({spec.source}): {len(jobs)} jobs"]
    fits = [j for j in jobs if getattr(j, "kind", "") != "design"]
    designs = [j for j in jobs if getattr(j, "kind", "") == "design"]
    for key in ("aircraft", "scale", "data", "noise", "model", "estimator") if fits else ():
        c = Counter(getattr(j, key) for j in fits)
        lines.append(f"  {key:<10} " + ", ".join(f"{k} ({v})" for k, v in c.items()))
    if designs:      # [[design]] sweeps: one prediction per design, no flight
        lines.append(f"  {'design':<10} {len(designs)} predicted design(s), no flight: "
                     + ", ".join(f"{k} ({v})" for k, v in Counter(getattr(j, "design", "") for j in designs)
                                 .items()))
    return "\n".join(lines)

def init_params(cls: type) -> set[str] | None:
    """Keyword names ``cls(...)`` accepts, or ``None`` if it takes ``**kwargs``."""
    sig = inspect.signature(cls)
    if any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
        return None
    return {p.name for p in sig.parameters.values()
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}


def failed_job(base: dict[str, Any], phase: str, exc: BaseException, t0: float
               ) -> dict[str, Any]:
    """The outcome record of a job that raised ``exc`` in ``phase`` (a failing job is data,
    not a crash: its type, message and traceback are stored beside ``base``); an interrupt or
    exit is raised again, never stored."""
    import time
    import traceback
    if isinstance(exc, KeyboardInterrupt | SystemExit):
        raise exc
    return {**base, "status": "error", "phase": phase, "error_type": type(exc).__name__,
            "message": str(exc), "traceback": "".join(traceback.format_exception(exc)),
            "elapsed": time.perf_counter() - t0}
