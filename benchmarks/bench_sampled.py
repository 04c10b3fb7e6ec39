"""The exact sampled-data response (``sample_time=``) against the continuous one, in one process.

    /work/venv/bin/python benchmarks/bench_sampled.py [--out benchmarks/results/bench_sampled.json]
                                                      [--repeat 5] [--timer wall|cpu]

What the exact model side of a held record costs (``aeframe.lti.held``: one Van Loan exponential
per free parameter, one batched inverse of ``zI - Phi`` over the frequencies), measured beside the
continuous Schur-engine route it replaces for such data:

* ``sensitivities_continuous`` / ``sensitivities_sampled``: ``model.sensitivities(omega, theta)``
  of C2 full (6 free rigid derivatives) on the 1/T bins of a 30-s record at 50 Hz inside the
  default band (0.1-12.5 rad/s), without and with ``sample_time=0.02``;
  ``*_batched_per_set`` the same for a batch of 64 sets, per set.
* ``fdmle_fit_continuous`` / ``fdmle_fit_sampled``: an fd-mle fit of C2 full (known noise, the
  transient estimated) to the Fourier transform of the design module's default 30-s Schroeder
  multisine at 50 Hz: the same frequency data with the sampling metadata removed (the continuous
  model, which the data's aliasing biases) and kept (the exact sampled model).
* ``fre_fit_continuous`` / ``fre_fit_sampled``: fre on flexwing full (10 free derivatives), an
  OMS record of 2 x 30 s at 50 Hz, 1-60 rad/s, SNR 20, likewise.

``ratios`` divide each sampled time by its continuous one (the cost factor of exactness).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
import timeit
import warnings
from pathlib import Path

import numpy as np

import aeframe
from aeframe.core.io import atomic_write_json

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_sampled.json"
TIMER = time.perf_counter


def timed(fn, repeat: int, per: int = 1, budget: float = 0.1) -> dict:
    timer = timeit.Timer(fn, timer=TIMER)
    first = timer.timeit(1)
    number = max(1, int(budget / max(first, 1e-7)))
    times = np.array(timer.repeat(repeat, number)) / number / per
    return {"median_s": float(np.median(times)), "min_s": float(times.min()),
            "number": int(number), "repeat": int(repeat)}


def _unsampled(fd):
    """The same data without ``input_hold``: the estimators then compare with the continuous
    response (the route before ``aeframe.lti.held``, less the feed-through's sinc)."""
    meta = {k: v for k, v in fd.metadata.items() if k != "input_hold"}
    return dataclasses.replace(fd, metadata=meta)


def run(repeat: int) -> dict:
    from aeframe.signals.mimo import mimo_response
    from aeframe.signals.oms import orthogonal_multisines
    from aeframe.studies import design

    noise = {"alpha": 1e-3, "q": 1e-3, "a_z": 5e-3}
    exp = design.Experiment("c2", duration=30, sample_rate=50, noise_std=noise)
    rec = aeframe.get_datasource("simulated-time", aircraft="c2", model="full",
                                 input=exp.input_samples(), sample_rate=50.0).load()
    rec = dataclasses.replace(rec, noise_std=np.array([noise[c] for c in rec.output_names]))
    fd = rec.to_frequency_data()
    model = aeframe.get_model("full", "c2")
    w, th = fd.omega, model.theta0
    rng = np.random.default_rng(7)
    ths = th * (1 + 0.05 * rng.standard_normal((64, th.size)))
    t: dict[str, dict] = {}
    t["sensitivities_continuous"] = timed(lambda: model.sensitivities(w, th), repeat)
    t["sensitivities_sampled"] = timed(lambda: model.sensitivities(w, th, sample_time=0.02),
                                       repeat)
    t["sensitivities_continuous_batched_per_set"] = timed(
        lambda: model.sensitivities(w, ths), repeat, per=64)
    t["sensitivities_sampled_batched_per_set"] = timed(
        lambda: model.sensitivities(w, ths, sample_time=0.02), repeat, per=64)
    est = aeframe.get_estimator("fd-mle", noise="known", covariance="white")
    plain = _unsampled(fd)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t["fdmle_fit_continuous"] = timed(lambda: est.fit(model, plain), repeat)
        t["fdmle_fit_sampled"] = timed(lambda: est.fit(model, fd), repeat)
        oms = orthogonal_multisines(["bf", "wf_in", "wf_out"], 30.0, 0.02, 1.0, 60.0,
                                    amplitude_deg=1.0, periods=2, restarts=0)
        frec = aeframe.get_datasource("simulated-time", aircraft="flexwing", sample_rate=50.0,
                                      input=oms.u, initial_state="periodic", noise_snr=20.0,
                                      seed=100).load()
        m = mimo_response(frec, "oms")
        flex = aeframe.get_model("full", "flexwing")
        fre = aeframe.get_estimator("fre")
        m_plain = _unsampled(m)
        t["fre_fit_continuous"] = timed(lambda: fre.fit(flex, m_plain), max(1, repeat // 2))
        t["fre_fit_sampled"] = timed(lambda: fre.fit(flex, m), max(1, repeat // 2))

    def ratio(a: str, b: str) -> float:
        return t[a]["median_s"] / t[b]["median_s"]

    return {
        "benchmark": "bench_sampled",
        "setup": {"c2_n_freq": int(w.size), "c2_n_states": int(model.statespace().A.shape[0]),
                  "c2_n_free": int(th.size), "flexwing_n_free": len(flex.free_names),
                  "dt": 0.02},
        "times": t,
        "ratios": {
            "sensitivities_sampled_over_continuous": ratio("sensitivities_sampled",
                                                           "sensitivities_continuous"),
            "sensitivities_batched_sampled_over_continuous": ratio(
                "sensitivities_sampled_batched_per_set", "sensitivities_continuous_batched_per_set"),
            "fdmle_fit_sampled_over_continuous": ratio("fdmle_fit_sampled", "fdmle_fit_continuous"),
            "fre_fit_sampled_over_continuous": ratio("fre_fit_sampled", "fre_fit_continuous"),
        },
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--timer", choices=("wall", "cpu"), default="wall")
    args = ap.parse_args(argv)
    global TIMER
    TIMER = time.thread_time if args.timer == "cpu" else time.perf_counter
    t0 = time.perf_counter()
    result = run(max(1, args.repeat))
    result["timer"] = args.timer
    result["loadavg"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    result["wall_s"] = time.perf_counter() - t0
    atomic_write_json(args.out, result)
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
