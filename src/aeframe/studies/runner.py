"""Running studies: one job in a worker (:func:`run_job`), a whole study in the client (:func:`run`)."""

from __future__ import annotations

import functools
import math
import os
import socket
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..core.errors import InputError
from .jobs import Job, _sha, derive_seed, failed_job, init_params
from .spec import SPEC_VERSION, DataSection, StudySpec, _build_model, _data_options
from .store import (
    PreparedOutcome,
    StudyLock,
    _log,
    _now,
    _write_outcome,
    job_paths,
    job_problem,
    manifest_hash,
    prepare_outcome,
    read_manifest,
    read_run_log,
    study_hash,
)

_AIRCRAFT_CACHE: dict[str, Any] = {}


def _aircraft_from_toml(text: str, source: str) -> Any:
    key = _sha(text)
    if key not in _AIRCRAFT_CACHE:
        from ..aero.aircraft import parse_aircraft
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
    if getattr(job, "kind", "") == "design":      # a [[design]] job: a prediction, no flight
        from .design_sweep import run_design_job
        return run_design_job(job)   # type: ignore[arg-type]
    import numpy as np

    from ..aero.equations import equivalent_derivatives
    from ..core.registry import REGISTRY, get_datasource, get_estimator

    t0 = time.perf_counter()
    phase = "aircraft"
    base = {"job": job.record(), "host": socket.gethostname(), "pid": os.getpid()}
    try:
        ac = _aircraft_from_toml(job.aircraft_toml, f"{job.aircraft_source} x{job.scale:g}")
        phase = "data"
        d = DataSection(source=job.data_source, label=job.data, noise_option=job.noise_option
                        or "noise_relative", options=job.data_options)
        params = init_params(REGISTRY.get("datasource", job.data_source))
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
        # a recording's data checks (a unit physics contradicts, ...) flag the result, as in fit
        result.add_checks(list((getattr(data, "metadata", None) or {}).get("data_checks", [])))
        phase = "per-derivative"
        relax_note = _per_derivative(result, model, data, job)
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
               "netcdf_bytes": None, "netcdf_note": "", "per_derivative_note": relax_note}
        if job.netcdf:
            phase = "netcdf"
            out["netcdf_bytes"], out["netcdf_note"] = _netcdf_bytes(
                result, truth, out["eq4"], derive_seed(job.id, "netcdf"), job.netcdf_draws,
                ac.name)
        out["elapsed"] = time.perf_counter() - t0
        return out
    except BaseException as exc:   # noqa: BLE001 - a failing job is data, not a crash
        return failed_job(base, phase, exc, t0)


def _per_derivative(result: Any, model: Any, data: Any, job: Job) -> str:
    """Per-derivative adequacy of a simplified model's fit
    (:func:`aeframe.estimation.relaxation.per_derivative_adequacy`, the ``full`` model refitted
    to the same data) into ``result.info["per_derivative"]``; returns why it was not computed
    (``""`` when it was). Computed on frequency-response data only: a time record would be
    Fourier-transformed for the two extra fits, which costs more than many time-domain jobs."""
    from ..core.data import FrequencyResponseData
    from ..estimation.relaxation import attach, per_derivative_adequacy, richer_model
    if richer_model(model) is None:
        return ""
    if not isinstance(data, FrequencyResponseData):
        return "per-derivative adequacy not computed: time-domain data"
    settings = None
    if job.estimator_name == "fd-mle":   # the job's own fd-mle settings (max_iter, floor, ...)
        keep = ("max_iter", "tol", "floor", "outputs", "noise")
        settings = {k: v for k, v in job.estimator_settings.items() if k in keep}
        if settings.get("noise") == "auto":
            settings.pop("noise")
    try:
        attach(result, per_derivative_adequacy(model, data, level=job.interval,
                                               settings=settings))
    except Exception as exc:         # noqa: BLE001 - the job's own result stands without it
        return f"per-derivative adequacy failed: {type(exc).__name__}: {exc}"
    return ""


def run_job_prepared(job: Job) -> PreparedOutcome:
    """:func:`run_job` with its record and netCDF encoded where it ran
    (:func:`~aeframe.studies.store.prepare_outcome`): what a study's workers return, so that the
    client only writes the bytes."""
    return prepare_outcome(job, run_job(job))


def run_job_written(out_dir: Path, job: Job) -> dict[str, Any]:
    """:func:`run_job`, its files written into the study folder ``out_dir`` where it ran (a
    worker sharing the client's file system); returns the status the client logs."""
    return _write_outcome(out_dir, job, run_job_prepared(job))


#: what a job writing netCDF imports on its first call (arviz pulls in matplotlib and
#: scipy.stats: seconds per worker process when each imports it after the fork)
_NETCDF_MODULES = ("aeframe.inference.adapter", "aeframe.inference.results", "arviz",
                   "xarray.backends.h5netcdf_", "h5netcdf")


def _preload(jobs: Sequence[Job], executor: Any) -> None:
    """Import the heavy modules the jobs need in this process, before a local pool's workers
    fork from it (and name them to a forkserver through ``executor.preload``).

    Outputs do not change: only where and when the imports happen.
    """
    import importlib
    if not any(j.netcdf for j in jobs):
        return
    if hasattr(executor, "preload"):
        executor.preload = list(_NETCDF_MODULES)
    if getattr(executor, "kind", "") != "local":
        return
    for name in _NETCDF_MODULES:
        try:
            importlib.import_module(name)
        except ImportError:          # the job records why it wrote no netCDF
            return


def _intervals(result: Any, p: float) -> tuple[dict[str, list[float]], str]:
    """Equal-tailed ``p`` intervals: sample quantiles if the result carries posterior samples,
    else the Gaussian ``theta +- z sigma``."""
    import numpy as np
    lo_q, hi_q = (1 - p) / 2, (1 + p) / 2
    names = list(result.parameter_names)
    if getattr(result, "idata", None) is not None:
        from ..inference.adapter import posterior_draws
        draws = posterior_draws(result.idata, names)
        return ({n: [float(np.quantile(draws[n], lo_q)), float(np.quantile(draws[n], hi_q))]
                 for n in names}, "samples")
    from statistics import NormalDist
    z = NormalDist().inv_cdf(hi_q)
    return ({n: [result.estimates[n] - z * result.std[n], result.estimates[n] + z * result.std[n]]
             for n in names}, "gaussian")


def _netcdf_bytes(result: Any, truth: Mapping[str, float], eq4: Mapping[str, float], seed: int,
                  draws: int, aircraft: str | None = None) -> tuple[bytes | None, str]:
    """The result's InferenceData as netCDF bytes (or ``None`` and the reason).

    Point estimators get the Gaussian approximation as ``draws`` seeded draws (4 chains); the
    pointwise log-likelihood and predictive groups are left out on purpose (they would make each
    file tens of MB; refit a single job with :mod:`aeframe.inference` when they are wanted).
    """
    import importlib.util
    if importlib.util.find_spec("aeframe.inference") is None:
        return None, "aeframe.inference is not available: netCDF not written"
    from ..inference.adapter import netcdf_bytes
    from ..inference.results import result_to_inference_data
    if getattr(result, "idata", None) is not None:
        idata = result.idata
    else:
        idata = result_to_inference_data(result, n_chains=4, n_draws=max(4, draws // 4),
                                         seed=seed, true_values=dict(truth),
                                         eq4_prediction=dict(eq4), aircraft=aircraft)
    # the first file of each layout is written by h5netcdf, later ones fill it in (~10x faster)
    return netcdf_bytes(idata), ""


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


def run(spec: StudySpec, out_dir: str | Path, executor: Any = None, *, resume: bool = False,
        max_jobs: int | None = None, progress: bool = True, report: bool = True,
        figures: bool = True, force: bool = False) -> StudyRun:
    """Run (or resume) a study and write its results and report under ``out_dir``.

    Parameters
    ----------
    spec
        A validated spec (:func:`load_spec`).
    out_dir
        Output directory: ``spec.toml`` (copy), ``jobs.json`` (manifest), ``jobs/<id>.json`` and
        ``.nc`` per finished job, ``jobs/<id>.error.json`` per failed job, ``run_log.jsonl``, and
        the report files (:func:`aeframe.studies.report.write_report`).
    executor
        An :class:`~aeframe.studies.executors.Executor` (default: a local process pool). It is closed on
        return.
    resume
        Continue a study in ``out_dir``: jobs whose results are complete are skipped; failed and
        missing jobs run, and so do damaged ones (unreadable or incomplete record, netCDF not
        matching the checksum in its record), which are named in the notes. Refused when
        ``out_dir`` holds a different study (its spec hash, :func:`~aeframe.studies.store.study_hash`,
        differs). Without it, ``out_dir`` must not hold results yet.
    force
        Start over: delete the results of whatever study ``out_dir`` holds (stated in the notes).
        A run holds an exclusive lock on ``out_dir`` (:class:`~aeframe.studies.store.StudyLock`)
        until it returns.
    max_jobs
        Run at most this many of the pending jobs (the rest stay pending for a later ``resume``).
    progress
        Show progress: a tqdm bar on a terminal, periodic log lines on stderr otherwise.
    report
        Write the tables and ``report.html`` at the end.
    figures
        Include the plots in the report.
    """
    from .design_sweep import study_jobs
    out = Path(out_dir)
    jobs = study_jobs(spec)
    if max_jobs is not None and (isinstance(max_jobs, bool) or not isinstance(max_jobs, int)
                                 or max_jobs < 0):
        raise InputError(f"max_jobs must be a non-negative integer, got {max_jobs!r}",
                         field="--max-jobs", fix="e.g. --max-jobs 100")
    if out.exists() and not out.is_dir():
        raise InputError(f"'{out}' is a file, not a folder", field="--out",
                         fix="give a folder for the study (it is created if missing)")
    lock = StudyLock(out).acquire()      # before reading what is there: no second writer
    try:
        return _run_locked(spec, out, jobs, lock, executor, resume=resume, force=force,
                           max_jobs=max_jobs, progress=progress, report=report, figures=figures)
    finally:
        lock.release()


def _previous_study(out: Path, jobs: list[Any], resume: bool, force: bool) -> list[str]:
    """Refuse to mix two studies in one folder; with ``force`` clear the old one. Returns notes."""
    import shutil
    jobs_dir = out / "jobs"
    has_results = jobs_dir.is_dir() and any(jobs_dir.iterdir())
    manifest = read_manifest(out)
    old_hash = manifest_hash(manifest) if manifest else None
    new_hash = study_hash(jobs)
    same = old_hash == new_hash if manifest else None
    if not has_results and not manifest:
        return []
    if not force:
        if not resume and has_results:
            raise InputError(f"{out} already holds study results", field="--out",
                             fix="pass --resume to continue that study, --force to start over, "
                                 "or choose a new directory")
        if same is False:
            assert manifest is not None           # same is None without a manifest
            old_name = manifest.get("study", "?")
            raise InputError(
                f"{out} holds a different study ('{old_name}', {len(manifest.get('jobs') or [])} "
                f"jobs, spec hash {str(old_hash)[:12]}) than this spec ({len(jobs)} jobs, spec "
                f"hash {new_hash[:12]}); resuming would mix or overwrite its results",
                field="--resume", fix="resume with the spec.toml stored in that folder, choose a "
                "new --out, or pass --force to replace the old study")
        return []
    n_ok = len(list(jobs_dir.glob("*.json"))) - len(list(jobs_dir.glob("*.error.json"))) \
        if jobs_dir.is_dir() else 0
    n_err = len(list(jobs_dir.glob("*.error.json"))) if jobs_dir.is_dir() else 0
    what = ("--force: replaced the previous study"
            + (f" '{manifest.get('study')}' (spec hash {str(old_hash)[:12]})" if manifest else "")
            + f" in {out}: deleted jobs/ ({n_ok} finished and {n_err} failed job record(s) with "
              "their netCDF files), jobs.json, spec.toml and run_log.jsonl; the report files are "
              "rewritten")
    if jobs_dir.is_dir():
        shutil.rmtree(jobs_dir)
    for name in ("jobs.json", "spec.toml", "run_log.jsonl"):
        (out / name).unlink(missing_ok=True)
    return [what]


def _run_locked(spec: StudySpec, out: Path, jobs: list[Any], lock: StudyLock, executor: Any, *,
                resume: bool, force: bool, max_jobs: int | None, progress: bool, report: bool,
                figures: bool) -> StudyRun:
    from ..core.io import atomic_write_json, atomic_write_text
    from .executors import LocalExecutor

    jobs_dir = out / "jobs"
    notes: list[str] = []
    if lock.stale:
        notes.append(f"a lock left by a run that died ({lock.stale}; that process is no longer "
                     "running) was found and taken over")
    notes += _previous_study(out, jobs, resume, force)
    done: set[str] = set()
    damaged: dict[str, str] = {}
    if resume:
        for j in jobs:
            problem = job_problem(out, j)
            if problem is None:
                done.add(j.id)
            elif problem != "missing":
                damaged[j.id] = problem
    for jid in damaged:          # a damaged record must not be read as a result while it reruns
        paths = job_paths(out, jid)
        paths["json"].unlink(missing_ok=True)
        paths["nc"].unlink(missing_ok=True)
    if damaged:
        notes.append(f"{len(damaged)} damaged job(s) found and rerun: "
                     + "; ".join(f"{k}: {v}" for k, v in list(damaged.items())[:10])
                     + (" ..." if len(damaged) > 10 else ""))
    pending = [j for j in jobs if j.id not in done]
    todo = pending if max_jobs is None else pending[:max_jobs]
    ex = executor if executor is not None else LocalExecutor()
    if todo:
        try:
            _preload(todo, ex)   # before the workers exist: forked workers inherit the imports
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
                                          "version": SPEC_VERSION, "spec_hash": study_hash(jobs),
                                          "jobs": [j.record() for j in jobs]})
    run_id = _sha(f"{_now()}-{os.getpid()}")[:8]
    if done:
        # a run killed between writing a job's record and logging it: the job is complete on
        # disk, so log it now (once), marked as recovered, and the log lists every finished job
        logged = {e.get("id") for e in read_run_log(out) if e.get("event") == "job"}
        for j in jobs:
            if j.id in done and j.id not in logged:
                _log(out, {"event": "job", "run": run_id, "id": j.id, "status": "ok",
                           "recovered": True})
    _log(out, {"event": "start", "run": run_id, "jobs": len(jobs), "done": len(done),
               "to_run": len(todo), "executor": ex.describe(), "damaged": damaged,
               "notes": notes})
    t0 = time.perf_counter()
    n_ok = n_failed = 0
    bar = None
    if progress and todo:    # a bar on a terminal, a log line every few seconds otherwise
        from ..core.progress import Progress
        bar = Progress(len(todo), f"study {spec.study.name}", "job")
    try:
        if todo:
            # workers on this machine write their own files (the client only logs); a
            # cluster's workers may not see this folder and send the encoded files back
            fn = (functools.partial(run_job_written, out)
                  if getattr(ex, "kind", "") in ("serial", "local") else run_job_prepared)
            for i, outcome in ex.imap_unordered(fn, todo):
                job = todo[i]
                # a dict: the status of files the worker wrote; else bytes or an exception
                rec = outcome if isinstance(outcome, dict) else _write_outcome(out, job, outcome)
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
                   elapsed=elapsed, notes=notes)
    if report:
        from .report import write_report
        rep = write_report(out, jobs, spec, figures=figures)
        res.report = rep.html
        res.notes += rep.notes
    return res


def execute(jobs: Sequence[Job], executor: Any = None, progress: str | None = None
            ) -> list[dict[str, Any]]:
    """Run ``jobs`` without writing files; outcomes in job order (used by the criterion).
    ``progress``: a description to show progress under (``None``: silent)."""
    from ..core.progress import Progress
    from .executors import SerialExecutor
    ex = executor if executor is not None else SerialExecutor()
    outcomes: list[dict[str, Any] | None] = [None] * len(jobs)
    bar = Progress(len(jobs), progress or "", "fit", enabled=progress is not None)
    try:
        for i, oc in ex.imap_unordered(run_job, list(jobs)):
            bar.update(1)
            if isinstance(oc, BaseException):
                oc = {"job": jobs[i].record(), "status": "error", "phase": "executor",
                      "error_type": type(oc).__name__, "message": str(oc), "traceback": ""}
            oc.pop("netcdf_bytes", None)
            outcomes[i] = oc
    finally:
        bar.close()
        if executor is None:
            ex.close()
    return outcomes   # type: ignore[return-value]

