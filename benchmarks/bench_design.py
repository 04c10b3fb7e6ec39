"""``aeframe design`` with its defaults on a 4-mode aircraft (C2): wall and CPU time of the whole
prediction (4 models x td-mle and fd-mle), against its baseline in the same process: one noisy
simulated flight fitted by the same 8 (model, estimator) pairs -- what one Monte-Carlo replicate
of the same question costs. The ratio says how many replicates the prediction replaces.

    python benchmarks/bench_design.py [--out bench_design.json] [--repeat 3]

Then the multi-effector aircraft ``flexwing`` (3 effectors, orthogonal phase-optimized
multisines): the whole prediction's wall time (``flexwing_design_wall_s``), and its default
input (:func:`aeframe.signals.oms.orthogonal_multisines`, Schroeder plus 3 random starts) with
the phase optimization limited to one BLAS thread, as shipped (``oms_one_thread_s``), against the
same call with the limit lifted (``oms_default_threads_s``: OpenBLAS's own thread count, the code
before issue 23's fix), interleaved, ``--repeat`` times each (medians; ``oms_threads_ratio`` =
default threads / one thread). Wall-clock on a shared machine: ``loadavg`` at the start and
``loadavg_end``, and ``blas_threads`` (OpenBLAS's pool size as found by threadpoolctl).

JSON fields: ``design_wall_s``, ``design_cpu_s``, ``one_replicate_wall_s``,
``ratio_design_over_replicate``, ``flexwing_design_wall_s``, ``oms_one_thread_s``,
``oms_default_threads_s``, ``oms_threads_ratio``, ``blas_threads``, ``loadavg``,
``loadavg_end``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import time
import warnings

import numpy as np
from threadpoolctl import threadpool_info

import aeframe
import aeframe.signals.oms as oms
from aeframe.studies import design


def oms_threads(repeat: int) -> dict:
    """flexwing's default OMS input with one BLAS thread (as shipped) and with the limit lifted."""
    exp = design.Experiment("flexwing")
    lo, hi = design.default_band(exp.aircraft, float(exp.duration), float(exp.sample_rate))

    def run() -> float:
        t0 = time.perf_counter()
        oms.orthogonal_multisines(list(exp.effectors or []), float(exp.duration), exp.dt, lo, hi,
                                  amplitude_deg=exp.amplitudes, seed=0)
        return time.perf_counter() - t0

    limited = oms.threadpool_limits
    one, many = [], []
    for _ in range(repeat):
        one.append(run())
        oms.threadpool_limits = lambda **kw: contextlib.nullcontext()     # the code before
        try:
            many.append(run())
        finally:
            oms.threadpool_limits = limited
    return {"oms_one_thread_s": float(np.median(one)),
            "oms_default_threads_s": float(np.median(many)),
            "oms_threads_ratio": float(np.median(many) / np.median(one)),
            "blas_threads": max((i["num_threads"] for i in threadpool_info()
                                 if i["user_api"] == "blas"), default=None)}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--out", default=None)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    warnings.simplefilter("ignore")
    load0 = os.getloadavg()[0]
    exp = design.Experiment("c2")
    design.predict(exp, ["rigid"], estimators=["td-mle"])      # warm-up: imports, engines
    t0, c0 = time.perf_counter(), time.process_time()
    pred = design.predict(exp)
    t_design, c_design = time.perf_counter() - t0, time.process_time() - c0

    t0 = time.perf_counter()
    data = aeframe.get_datasource("simulated-time", aircraft="c2", model="full",
                                  input=pred.input, sample_rate=exp.sample_rate,
                                  noise_std={c: exp.noise[c] for c in pred.output_names}, seed=1).load()
    for est in design.DEFAULT_ESTIMATORS:
        for label, opts in design.default_models(exp.aircraft).items():
            aeframe.get_estimator(est, noise="known", covariance="white").fit(
                aeframe.get_model(label, "c2", **opts), data)
    t_rep = time.perf_counter() - t0
    t0 = time.perf_counter()
    design.predict(design.Experiment("flexwing"))
    t_flex = time.perf_counter() - t0
    out = {"design_wall_s": t_design, "design_cpu_s": c_design, "one_replicate_wall_s": t_rep,
           "ratio_design_over_replicate": t_design / t_rep, "flexwing_design_wall_s": t_flex,
           **oms_threads(args.repeat), "loadavg": load0, "loadavg_end": os.getloadavg()[0]}
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
