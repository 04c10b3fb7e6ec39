"""MCMC speed: vectorized vs walker-by-walker log-probability, and effective samples per minute.

    /work/venv/bin/python benchmarks/bench_mcmc.py [--n-freq 200] [--quick] [--out bench.json]

For the rigid and the full model of C2 (six free derivatives, data with 5 % noise on the default
200-point grid):

* ``evals_per_s``: log-posterior evaluations per second (a) vectorized, a half-ensemble of the
  default ensemble (64 walkers: 32 per call) in one batched call -- what emcee's red-blue moves
  pass -- and (b) walker by walker, one call per parameter set (``vectorize=False``), measured in
  the same process on the same points. Target: ratio >= 10. ``vectorized_16``/``ratio_16``: the
  same with 16 per call (a 32-walker ensemble).
* ``ess_per_minute``: the slowest parameter's bulk ESS of a default ``mcmc`` fit divided by the
  fit's wall time (fd-mle start, sampling, diagnostics and InferenceData included). Target for the
  full model: >= 2000 per minute. ``fit_32_walkers``: the same with 32 walkers, the evidence for
  the default ensemble size.
* ``moves``: the same fit with emcee's plain stretch move, the baseline for aeframe's default
  differential-evolution mix (same process; ``--quick`` skips it).

Timings are wall-clock on a possibly shared 2-core machine: compare the ratios.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

import aeframe
from aeframe.core.errors import EstimationWarning
from aeframe_plugins.mcmc import default_nwalkers


def _rate(fn, n_evals_per_call: int, min_time: float = 1.0) -> float:
    fn()                                            # warm caches
    calls, t0 = 0, time.perf_counter()
    while True:
        fn()
        calls += 1
        dt = time.perf_counter() - t0
        if dt >= min_time and calls >= 3:
            return calls * n_evals_per_call / dt


def bench_model(name: str, n_freq: int, quick: bool) -> dict:
    data = aeframe.get_datasource("simulated-frequency", aircraft="c2", noise_relative=0.05,
                                  seed=11, n_freq=n_freq).load()
    model = aeframe.get_model(name, "c2")
    est = aeframe.get_estimator("mcmc", seed=0, progress=False)
    prob, names = est.log_probability(model, data)
    fd = aeframe.get_estimator("fd-mle", noise="known").fit(model, data)
    rng = np.random.default_rng(0)
    nw = default_nwalkers(len(names))
    half = nw // 2                                  # what emcee's red-blue moves pass per call
    X = fd.theta + rng.standard_normal((max(half, 32), len(names))) @ np.linalg.cholesky(fd.covariance).T
    vec = _rate(lambda: prob(X[:half]), half)
    vec16 = _rate(lambda: prob(X[:16]), 16)
    single = _rate(lambda: [prob.single(x) for x in X[:16]], 16)
    out = {"n_free": len(names), "n_freq": n_freq, "default_nwalkers": nw,
           "evals_per_s": {"vectorized_default": vec, "per_call_default": half,
                           "walker_by_walker": single, "ratio": vec / single,
                           "vectorized_16": vec16, "ratio_16": vec16 / single}}

    def fit(**settings):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", EstimationWarning)
            t0 = time.perf_counter()
            res = aeframe.get_estimator("mcmc", seed=0, progress=False, **settings).fit(
                aeframe.get_model(name, "c2"), data)
            wall = time.perf_counter() - t0
        ess = min(d["ess_bulk"] for d in res.info["diagnostics"].values())
        return {"wall_s": wall, "ess_bulk_min": ess, "ess_per_minute": 60 * ess / wall,
                "n_steps": res.n_iterations, "tau_max": res.info["tau_max"],
                "stopped_by": res.info["stopped_by"], "nwalkers": res.info["nwalkers"],
                "acceptance": res.info["acceptance_fraction"],
                "n_log_prob_evals": res.info["n_log_prob_evals"]}

    out["default_fit"] = fit()
    out["fit_32_walkers"] = fit(nwalkers=32)        # the smaller ensemble the default replaced
    if not quick:
        import emcee
        out["stretch_move_fit"] = fit(moves=emcee.moves.StretchMove())
        out["tau_ratio_stretch_over_default"] = (out["stretch_move_fit"]["tau_max"]
                                                 / out["default_fit"]["tau_max"])
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-freq", type=int, default=200)
    p.add_argument("--quick", action="store_true", help="skip the stretch-move baseline fits")
    p.add_argument("--out", type=Path, help="also write the JSON here")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    import emcee  # noqa: F401  (import time outside the measurements)

    from aeframe import inference
    inference._az()
    res = {"benchmark": "bench_mcmc", "aeframe_version": aeframe.__version__,
           "models": {m: bench_model(m, args.n_freq, args.quick) for m in ("rigid", "full")}}
    full = res["models"]["full"]
    res["targets"] = {
        "vectorized_over_walker_by_walker_ge_10": {
            m: r["evals_per_s"]["ratio"] >= 10 for m, r in res["models"].items()},
        "full_model_ess_per_minute_ge_2000": full["default_fit"]["ess_per_minute"] >= 2000,
    }
    res["total_s"] = time.perf_counter() - t0
    text = json.dumps(res, indent=2)
    print(text)
    if args.out:
        from aeframe.core.io import atomic_write_text
        atomic_write_text(args.out, text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
