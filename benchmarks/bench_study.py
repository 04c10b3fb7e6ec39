"""Study throughput: jobs per minute on 1 and 2 local workers, and the Dask executor's overhead.

    /work/venv/bin/python benchmarks/bench_study.py [--replicates 30] [--netcdf] [--out bench.json]

A small fd-mle study (C2 at two frequency scales, rigid and truncated models, ``replicates`` noisy
replicates each) runs on: the serial executor (the in-process baseline), a local process pool of
1 and of 2 workers, and a Dask LocalCluster of 2 single-threaded worker processes. Executor start-up
(process pool, cluster) is timed separately from the jobs. Reported:

* ``jobs_per_minute`` per executor and ``scaling_local_2_over_1`` (ideal 2 on 2 free cores);
* ``dask_overhead_per_job_s``: (Dask time - local-2 time) / jobs, both with 2 workers, and the
  ratio of their throughputs; ``dask-pair-2`` (unless ``--no-dask``): the same on a
  ``dask scheduler`` and a ``dask worker --nworkers 2 --nthreads 1`` started by this script on
  127.0.0.1 (what a multi-machine cluster looks like to the study, minus the network), with
  ``dask_pair_overhead_per_job_s``;
* ``loadavg_start`` / ``loadavg_end``: the machine's load average around the run;
* ``startup_s`` per executor, and ``cores_busy``: CPU seconds of this process and its workers over
  wall seconds -- on a shared machine a scaling ratio below 2 with ``cores_busy`` well below 2
  means the cores were taken by other work, not that the pool did not run in parallel.

* ``netcdf_writers`` (with ``--netcdf``): the same jobs run serially in this process with
  ``run_job`` and the ``.nc`` written (a) whole by h5netcdf for every job (the writer before
  issue 11), (b) by ``aeframe.inference.adapter.netcdf_bytes`` (h5netcdf for the first file of a
  layout, later files filled into it with h5py), and (c) without netCDF: jobs/s, ms per job
  and per ``.nc``, the ratio (b)/(a), and that every file (b) wrote reads back with
  ``arviz.from_netcdf`` to the values of (a).

Timings are wall-clock on a possibly shared machine: compare ratios measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
import warnings
from pathlib import Path

from aeframe import studies as study
from aeframe.studies.executors import DaskExecutor, LocalExecutor, SerialExecutor


def make_spec(replicates: int, netcdf: bool) -> study.StudySpec:
    doc = {
        "study": {"name": "bench", "seed": 3, "replicates": replicates, "netcdf": netcdf},
        "aircraft": [{"source": "c2", "frequency_scale": [1.0, 1.25]}],
        "data": [{"label": "sim", "noise": [0.02],
                  "options": {"n_freq": 100, "omega_min": 0.5, "omega_max": 60.0}}],
        "models": [{"name": "rigid"}, {"name": "truncated", "options": {"keep": [1, 2]}}],
        "estimators": [{"name": "fd-mle"}],
    }
    return study.parse_spec(doc, source="bench_study.py")


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def time_executor(spec: study.StudySpec, make, root: Path, name: str) -> dict:
    ex = make()
    c0 = _cpu()
    t0 = time.perf_counter()
    ex.start()
    startup = time.perf_counter() - t0
    t1 = time.perf_counter()
    res = study.run(spec, root / name, ex, progress=False, report=False)   # closes ex
    jobs_s = time.perf_counter() - t1
    cpu = _cpu() - c0       # this process + its joined workers
    assert res.n_failed == 0, f"{name}: {res.n_failed} jobs failed"
    return {"executor": ex.describe(), "jobs": res.n_run, "startup_s": startup,
            "jobs_s": jobs_s, "jobs_per_minute": 60.0 * res.n_run / jobs_s,
            "cpu_s": cpu, "cores_busy": cpu / (startup + jobs_s)}


def _whole_h5netcdf(obj) -> bytes:
    """The writer before issue 11: every file written whole by h5netcdf."""
    from aeframe.inference.adapter import as_inference_data, save_netcdf
    with tempfile.TemporaryDirectory() as tmp:
        return save_netcdf(as_inference_data(obj), Path(tmp) / "result.nc").read_bytes()


def netcdf_writers(spec: study.StudySpec, root: Path) -> dict:
    """Serial ``run_job`` throughput with each netCDF writer, in this process, interleaved."""
    import dataclasses

    import arviz as az
    import numpy as np

    from aeframe.inference import adapter
    from aeframe.studies.runner import run_job
    jobs = study.expand_jobs(spec)
    fast = adapter.netcdf_bytes
    run_job(jobs[0])                       # imports and caches outside the timings
    variants = {"h5netcdf_whole": (_whole_h5netcdf, jobs),
                "template_fill": (fast, jobs),
                "no_netcdf": (fast, [dataclasses.replace(j, netcdf=False) for j in jobs])}
    times: dict[str, list[float]] = {k: [] for k in variants}
    files: dict[str, list[bytes]] = {k: [] for k in variants}
    for i in range(len(jobs)):             # interleaved: load changes hit all three alike
        for name, (writer, js) in variants.items():
            adapter.netcdf_bytes = writer
            try:
                t0 = time.perf_counter()
                out = run_job(js[i])
                times[name].append(time.perf_counter() - t0)
            finally:
                adapter.netcdf_bytes = fast
            assert out["status"] == "ok", out.get("message")
            if out["netcdf_bytes"] is not None:
                files[name].append(out["netcdf_bytes"])
    # every template-filled file reads back (arviz) to the values h5netcdf wrote whole
    for k, (a, b) in enumerate(zip(files["template_fill"], files["h5netcdf_whole"], strict=True)):
        pa, pb = root / f"fill{k}.nc", root / f"whole{k}.nc"
        pa.write_bytes(a)
        pb.write_bytes(b)
        ia, ib = az.from_netcdf(str(pa)), az.from_netcdf(str(pb))
        assert ia.groups() == ib.groups()
        for g in ia.groups():
            da, db = getattr(ia, g), getattr(ib, g)
            assert set(da.variables) == set(db.variables)
            for v in da.variables:
                assert np.array_equal(da[v].values, db[v].values), (g, v)
    res = {}
    for name in variants:
        t = np.asarray(times[name])
        res[name] = {"jobs": len(t), "jobs_per_s": len(t) / t.sum(),
                     "median_ms_per_job": 1e3 * float(np.median(t)),
                     "mean_nc_bytes": float(np.mean([len(b) for b in files[name]]))
                     if files[name] else 0.0}
    base = res["no_netcdf"]["median_ms_per_job"]
    for name in ("h5netcdf_whole", "template_fill"):
        res[name]["median_ms_per_nc"] = res[name]["median_ms_per_job"] - base
    res["template_over_whole_jobs_per_s"] = (res["template_fill"]["jobs_per_s"]
                                             / res["h5netcdf_whole"]["jobs_per_s"])
    res["files_read_back_equal"] = len(files["template_fill"])
    return res


def _free_port() -> int:
    import socket
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        return sk.getsockname()[1]


class DaskPair:
    """A ``dask scheduler`` and one ``dask worker`` process with 2 single-threaded workers on
    127.0.0.1, started and stopped by this benchmark (by their own process ids)."""

    def __init__(self, workers: int = 2) -> None:
        import shutil
        import subprocess
        import sys
        dask_cli = shutil.which("dask", path=str(Path(sys.executable).parent)) or "dask"
        self.address = f"tcp://127.0.0.1:{_free_port()}"
        port = self.address.rsplit(":", 1)[1]
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
        self.procs = [subprocess.Popen([dask_cli, "scheduler", "--host", "127.0.0.1", "--port",
                                        port, "--no-dashboard"], **quiet)]
        self.procs.append(subprocess.Popen([dask_cli, "worker", self.address, "--nworkers",
                                            str(workers), "--nthreads", "1", "--no-dashboard"],
                                           **quiet))
        from distributed import Client
        deadline = time.monotonic() + 120
        while True:
            try:
                with Client(self.address, timeout="10s") as c:
                    c.wait_for_workers(workers, timeout=max(1.0, deadline - time.monotonic()))
                break
            except (OSError, TimeoutError):
                if time.monotonic() > deadline:
                    self.close()
                    raise
                time.sleep(0.5)

    def close(self) -> None:
        for p in reversed(self.procs):
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=30)
            except Exception:
                p.kill()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--replicates", type=int, default=30, help="replicates per condition")
    ap.add_argument("--netcdf", action="store_true", help="also write the netCDF files")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask executor")
    ap.add_argument("--writers-only", action="store_true",
                    help="with --netcdf: only the netCDF writer comparison, no executors")
    ap.add_argument("--out", default=None, help="write the JSON here as well")
    args = ap.parse_args()
    spec = make_spec(args.replicates, args.netcdf)
    n_jobs = len(study.expand_jobs(spec))
    out: dict = {"benchmark": "bench_study", "n_jobs": n_jobs, "netcdf": args.netcdf,
                 "cpu_count": os.cpu_count(), "loadavg_start": list(os.getloadavg()),
                 "results": {}}
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        root = Path(tmp)
        if args.netcdf:
            (root / "writers").mkdir()
            out["netcdf_writers"] = netcdf_writers(spec, root / "writers")
            out["loadavg_after_writers"] = list(os.getloadavg())
        if args.writers_only:
            out["loadavg_end"] = list(os.getloadavg())
            print(json.dumps(out, indent=2))
            return
        r = out["results"]
        r["serial"] = time_executor(spec, SerialExecutor, root, "serial")
        r["local-1"] = time_executor(spec, lambda: LocalExecutor(workers=1), root, "local1")
        r["local-2"] = time_executor(spec, lambda: LocalExecutor(workers=2), root, "local2")
        if not args.no_dask:
            r["dask-2"] = time_executor(spec, lambda: DaskExecutor(workers=2, processes=True),
                                        root, "dask2")
            t0 = time.perf_counter()
            pair = DaskPair(2)
            pair_start = time.perf_counter() - t0
            try:
                r["dask-pair-2"] = time_executor(spec, lambda: DaskExecutor(address=pair.address),
                                                 root, "daskpair2")
                r["dask-pair-2"]["cluster_start_s"] = pair_start
                r["dask-pair-2"]["note"] = ("cores_busy counts this process only: the scheduler "
                                            "and workers are not its children")
            finally:
                pair.close()
    out["loadavg_end"] = list(os.getloadavg())
    r = out["results"]
    out["scaling_local_2_over_1"] = r["local-2"]["jobs_per_minute"] / r["local-1"]["jobs_per_minute"]
    out["local_1_over_serial"] = r["local-1"]["jobs_per_minute"] / r["serial"]["jobs_per_minute"]
    if "dask-2" in r:
        out["dask_overhead_per_job_s"] = (r["dask-2"]["jobs_s"] - r["local-2"]["jobs_s"]) / n_jobs
        out["dask_over_local_2_throughput"] = (r["dask-2"]["jobs_per_minute"]
                                               / r["local-2"]["jobs_per_minute"])
    if "dask-pair-2" in r:
        out["dask_pair_overhead_per_job_s"] = ((r["dask-pair-2"]["jobs_s"] - r["local-2"]["jobs_s"])
                                               / n_jobs)
        out["dask_pair_over_local_2_throughput"] = (r["dask-pair-2"]["jobs_per_minute"]
                                                    / r["local-2"]["jobs_per_minute"])
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
