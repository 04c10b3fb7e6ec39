"""The job store: the one owner of a study folder's on-disk layout.

``DIR/jobs/<id>.json`` (completion record, written last), ``DIR/jobs/<id>.nc`` (InferenceData),
``DIR/jobs/<id>.error.json`` (failure), ``DIR/run_log.jsonl``. Runner and report both go through
these functions."""

from __future__ import annotations

import json
import traceback
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from .jobs import Job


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
    from ..core.io import atomic_write_bytes, atomic_write_json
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

