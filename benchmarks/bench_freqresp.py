"""Frequency-response speed: aeframe's Schur route against python-control and a plain solve loop.

    /work/venv/bin/python benchmarks/bench_freqresp.py [--out benchmarks/results/bench_freqresp.json]
                                                       [--repeat 7] [--n-freq 200] [--batch 64]
                                                       [--timer wall|cpu]

Everything is measured in one process on the full 4-mode model of C2 (six free rigid derivatives,
the default 200-point grid 0.1-100 rad/s) at parameter sets scattered 5 % around the aircraft's
values:

* ``aeframe_single``: ``model.frequency_response(omega, theta)`` for one parameter set.
* ``aeframe_batched_per_set``: one call with ``theta`` of shape ``(64, 6)``, divided by 64 (what a
  vectorized MCMC ensemble pays per walker); ``aeframe_batched_32_per_set`` likewise for 32.
* ``control``: ``control.StateSpace(A, B, C, D).frequency_response(omega)`` for one parameter set
  (the matrices from ``model.statespace(theta)``, their assembly not timed); ``control_eval_only``
  the same on a system built beforehand.
* ``solve_loop``: a Python loop over the frequencies with one ``np.linalg.solve`` each.
* ``sensitivities`` / ``sensitivities_batched_per_set``: ``model.sensitivities`` (response and its
  six derivatives), single and batched.
* ``general_*``: a model that is not affine in its free parameters (``Cz_alpha, omega_1``), which
  assembles every parameter set in Python.
* ``modal_*``: ``omega_1..4`` and ``zeta_1..4`` free (not affine): ``modal_batched_per_set`` one
  call with a batch of 64 (batched assembly, then the multi-affine route of
  :mod:`aeframe.lti.multiaffine`: monomials of the changed entries times frequency-only
  coefficients, one matrix product; the row-partition elimination when that does not apply),
  ``modal_single``, ``modal_sensitivities_batched_per_set``; ``modal_before_batched_per_set`` the
  route this replaced (one ``assemble`` per set, the rows-and-columns Schur engine), re-run here;
  ``control_modal`` python-control on one of those sets.
* ``fdmle_second_fit_new_data``: an fd-mle fit on a new model instance of C2 and new noisy data
  (2 % relative noise, 8 seeds in turn), the aircraft parse and the linearization and engines
  reused from the caches; ``fdmle_fit_cold_caches`` the same with those caches emptied first.
* ``fdmle_fit_case1``: ``get_estimator("fd-mle").fit(get_model("full", "c2"), data)`` on the
  noise-free simulated case 1 -- model construction and its linearization included;
  ``fdmle_fit_case1_prebuilt_model`` reuses one model.

Each entry is the median (and minimum) over ``--repeat`` repeats of a ``timeit`` loop of about
0.08 s, in seconds per call (per parameter set where the name says so). ``ratios`` divide the baselines by
aeframe's times; ``accuracy`` is the largest elementwise relative difference from python-control on
the benchmarked parameter sets. Timings are wall-clock on a possibly shared machine (the load
average is recorded): compare the ratios, which are measured side by side.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import timeit
import warnings
from pathlib import Path

import numpy as np

import aeframe
from aeframe.core.errors import EstimationWarning
from aeframe.core.io import atomic_write_json

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_freqresp.json"


#: the clock of every measurement: ``time.perf_counter`` (wall) or, with ``--timer cpu``, this
#: thread's CPU time, which leaves out the time other processes take the cores from it
TIMER = time.perf_counter


def timed(fn, repeat: int, per: int = 1, budget: float = 0.08) -> dict:
    """Median and minimum seconds per call of ``fn`` (divided by ``per``) over ``repeat`` repeats
    of a ``timeit`` loop lasting about ``budget`` seconds."""
    timer = timeit.Timer(fn, timer=TIMER)
    first = timer.timeit(1)                               # also warms caches (engines, workspaces)
    number = max(1, int(budget / max(min(first, timer.timeit(1)), 1e-7)))
    times = np.array(timer.repeat(repeat, number)) / number / per
    return {"median_s": float(np.median(times)), "min_s": float(times.min()),
            "number": int(number), "repeat": int(repeat)}


def solve_loop(A, B, C, D, omega):
    """The obvious implementation: one dense solve per frequency."""
    eye = np.eye(A.shape[0])
    out = np.empty((omega.size, C.shape[0], B.shape[1]), dtype=complex)
    for k, w in enumerate(omega):
        out[k] = C @ np.linalg.solve(1j * w * eye - A, B) + D
    return out


def control_response(ss, omega) -> np.ndarray:
    import control
    resp = control.StateSpace(ss.A, ss.B, ss.C, ss.D).frequency_response(omega)
    return np.moveaxis(np.asarray(resp.complex).reshape(ss.C.shape[0], ss.B.shape[1], omega.size),
                       -1, 0)


def _before_route(model, omega, thetas) -> np.ndarray:
    """The non-affine route before issue 11: one Python assembly per parameter set, then the
    Schur engine partitioned on every state whose rows *or* columns vary."""
    from aeframe.core.model import Model
    from aeframe.lti.engine import SchurFrequencyResponse
    lin = model._linearization()
    key = ("before", omega.tobytes())
    eng = lin.engines.get(key)
    if eng is None:
        ss = lin.ss0
        eng = lin.engines[key] = SchurFrequencyResponse(ss.A, ss.B, ss.C, ss.D, lin.p_index, omega)
    full, _ = model._full_vectors(thetas)
    ss = Model.assemble_batch(model, model._batch_values(full))     # the per-set loop
    App, Bp, Cp = eng.blocks(ss.A, ss.B, ss.C)
    return eng.evaluate(App, Bp, Cp, ss.D)


def machine_info() -> dict:
    import control
    import scipy
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), cpu)
    except OSError:
        pass
    return {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "control": control.__version__, "aeframe": aeframe.__version__,
            "cpu_count": os.cpu_count(), "cpu": cpu, "machine": platform.machine(),
            "platform": platform.platform(),
            "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def run(repeat: int, n_freq: int, batch: int) -> dict:
    import control
    omega = np.logspace(-1, 2, n_freq)
    model = aeframe.get_model("full", "c2")
    rng = np.random.default_rng(2024)
    theta0 = model.theta0
    thetas = theta0 * (1.0 + 0.05 * rng.standard_normal((batch, theta0.size)))
    theta = thetas[0]
    ss = model.statespace(theta)
    sys_ = control.StateSpace(ss.A, ss.B, ss.C, ss.D)

    t = {}
    t["aeframe_single"] = timed(lambda: model.frequency_response(omega, theta), repeat)
    t["aeframe_batched_per_set"] = timed(lambda: model.frequency_response(omega, thetas), repeat,
                                         per=batch)
    half = thetas[: max(1, batch // 2)]
    t["aeframe_batched_32_per_set"] = timed(lambda: model.frequency_response(omega, half), repeat,
                                            per=half.shape[0])
    t["control"] = timed(lambda: control.StateSpace(ss.A, ss.B, ss.C, ss.D).frequency_response(omega),
                         repeat)
    t["control_eval_only"] = timed(lambda: sys_.frequency_response(omega), repeat)
    t["solve_loop"] = timed(lambda: solve_loop(ss.A, ss.B, ss.C, ss.D, omega), repeat)
    t["sensitivities"] = timed(lambda: model.sensitivities(omega, theta), repeat)
    t["sensitivities_batched_per_set"] = timed(lambda: model.sensitivities(omega, thetas), repeat,
                                               per=batch)

    general = aeframe.get_model("full", "c2", free=["Cz_alpha", "omega_1"])
    g_thetas = general.theta0 * (1.0 + 0.05 * rng.standard_normal((batch, 2)))
    t["general_single"] = timed(lambda: general.frequency_response(omega, g_thetas[0]), repeat)
    t["general_batched_per_set"] = timed(lambda: general.frequency_response(omega, g_thetas),
                                         repeat, per=batch)
    t["general_sensitivities"] = timed(lambda: general.sensitivities(omega, g_thetas[0]), repeat)

    modal_names = [f"omega_{i}" for i in range(1, 5)] + [f"zeta_{i}" for i in range(1, 5)]
    modal = aeframe.get_model("full", "c2", free=modal_names)
    m_thetas = modal.theta0 * (1.0 + 0.05 * rng.standard_normal((batch, len(modal_names))))
    t["modal_single"] = timed(lambda: modal.frequency_response(omega, m_thetas[0]), repeat)
    t["modal_batched_per_set"] = timed(lambda: modal.frequency_response(omega, m_thetas), repeat,
                                       per=batch)
    t["modal_sensitivities_batched_per_set"] = timed(lambda: modal.sensitivities(omega, m_thetas),
                                                     repeat, per=batch)
    t["modal_before_batched_per_set"] = timed(lambda: _before_route(modal, omega, m_thetas),
                                              max(1, repeat // 3), per=batch)
    m_ss = modal.statespace(m_thetas[0])
    t["control_modal"] = timed(
        lambda: control.StateSpace(m_ss.A, m_ss.B, m_ss.C, m_ss.D).frequency_response(omega), repeat)
    H_modal = modal.frequency_response(omega, m_thetas)
    modal_err = 0.0
    for b in range(batch):
        ref = control_response(modal.statespace(m_thetas[b]), omega)
        modal_err = max(modal_err, float(np.max(np.abs(H_modal[b] - ref) / np.abs(ref))))
    H_before = _before_route(modal, omega, m_thetas)
    before_diff = float(np.max(np.abs(H_before - H_modal) / np.abs(H_before)))

    data = aeframe.get_datasource("simulated-frequency", aircraft="c2").load()
    est = aeframe.get_estimator("fd-mle")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)
        t["fdmle_fit_case1"] = timed(lambda: est.fit(aeframe.get_model("full", "c2"), data), repeat)
        prebuilt = aeframe.get_model("full", "c2")
        t["fdmle_fit_case1_prebuilt_model"] = timed(lambda: est.fit(prebuilt, data), repeat)
        fit = est.fit(aeframe.get_model("full", "c2"), data)
        # per-fit overhead (issue 11): a new model instance and new (noisy) data every fit, as a
        # study runs them; "cold" empties the parse and linearization caches before each fit
        noisy = [aeframe.get_datasource("simulated-frequency", aircraft="c2", noise_relative=0.02,
                                        seed=i).load() for i in range(8)]
        cycle = iter(range(10**9))
        t["fdmle_second_fit_new_data"] = timed(
            lambda: est.fit(aeframe.get_model("full", "c2"), noisy[next(cycle) % 8]), repeat)

        def cold():
            from aeframe.aero import aircraft as _ac
            from aeframe.core import model as _model
            _ac._PARSED.clear()
            _model._SHARED_LINEARIZATIONS.clear()
            return est.fit(aeframe.get_model("full", "c2"), noisy[next(cycle) % 8])
        t["fdmle_fit_cold_caches"] = timed(cold, repeat)

    # accuracy of what was timed, against python-control
    H_single = model.frequency_response(omega, theta)
    H_batch = model.frequency_response(omega, thetas)
    err = 0.0
    for b in range(batch):
        ref = control_response(model.statespace(thetas[b]), omega)
        err = max(err, float(np.max(np.abs(H_batch[b] - ref) / np.abs(ref))))
    ref0 = control_response(ss, omega)
    err = max(err, float(np.max(np.abs(H_single - ref0) / np.abs(ref0))))
    loop_err = float(np.max(np.abs(solve_loop(ss.A, ss.B, ss.C, ss.D, omega) - ref0) / np.abs(ref0)))

    def ratio(a, b):
        return t[a]["median_s"] / t[b]["median_s"]

    ratios = {
        "control_over_aeframe_single": ratio("control", "aeframe_single"),
        "control_over_aeframe_batched_per_set": ratio("control", "aeframe_batched_per_set"),
        "control_eval_only_over_aeframe_batched_per_set":
            ratio("control_eval_only", "aeframe_batched_per_set"),
        "loop_over_aeframe_single": ratio("solve_loop", "aeframe_single"),
        "loop_over_aeframe_batched_per_set": ratio("solve_loop", "aeframe_batched_per_set"),
        "control_over_sensitivities": ratio("control", "sensitivities"),
        "control_over_modal_batched_per_set": ratio("control_modal", "modal_batched_per_set"),
        "control_over_modal_single": ratio("control_modal", "modal_single"),
        "control_over_modal_sensitivities_batched_per_set":
            ratio("control_modal", "modal_sensitivities_batched_per_set"),
        "modal_before_over_after_batched": ratio("modal_before_batched_per_set",
                                                 "modal_batched_per_set"),
    }
    return {
        "benchmark": "bench_freqresp",
        "setup": {"model": "full", "aircraft": "c2", "n_states": int(ss.A.shape[0]),
                  "n_free": int(theta0.size), "free": model.free_names, "n_freq": n_freq,
                  "omega_range_rad_s": [float(omega[0]), float(omega[-1])], "batch": batch,
                  "theta_spread": 0.05},
        "times": t,
        "ratios": ratios,
        "targets": {"control_over_aeframe_batched_per_set": ">= 100",
                    "control_over_modal_batched_per_set": ">= 200",
                    "modal_max_rel_err_vs_control": "<= 1e-10",
                    "fdmle_fit_case1_median_s": "< 0.05",
                    "fdmle_second_fit_new_data_median_s": "<= 0.005"},
        "meets_targets": {
            "control_over_aeframe_batched_per_set":
                ratios["control_over_aeframe_batched_per_set"] >= 100.0,
            "control_over_modal_batched_per_set":
                ratios["control_over_modal_batched_per_set"] >= 200.0,
            "modal_max_rel_err_vs_control": modal_err <= 1e-10,
            "fdmle_fit_case1": t["fdmle_fit_case1"]["median_s"] < 0.05,
            "fdmle_second_fit_new_data": t["fdmle_second_fit_new_data"]["median_s"] <= 0.005},
        "accuracy": {"aeframe_max_rel_err_vs_control": err,
                     "modal_max_rel_err_vs_control": modal_err,
                     "modal_before_max_rel_diff": before_diff,
                     "solve_loop_max_rel_err_vs_control": loop_err,
                     "fdmle_case1_converged": bool(fit.converged),
                     "fdmle_case1_iterations": int(fit.n_iterations)},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON result file (written atomically)")
    ap.add_argument("--repeat", type=int, default=7, help="timeit repeats per measurement (median)")
    ap.add_argument("--n-freq", type=int, default=200)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--timer", choices=("wall", "cpu"), default="wall",
                    help="wall clock, or this thread's CPU time (for a loaded machine)")
    args = ap.parse_args(argv)
    global TIMER
    TIMER = time.thread_time if args.timer == "cpu" else time.perf_counter
    if args.repeat < 1 or args.n_freq < 2 or args.batch < 2:
        ap.error("need --repeat >= 1, --n-freq >= 2, --batch >= 2")
    t0 = time.perf_counter()
    info = machine_info()
    result = run(args.repeat, args.n_freq, args.batch)
    info["loadavg_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    result["machine"] = info
    result["timer"] = args.timer
    result["wall_s"] = time.perf_counter() - t0
    atomic_write_json(args.out, result)
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
