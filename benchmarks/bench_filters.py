"""Kalman-filter and Fourier-transform speed.

    /work/venv/bin/python benchmarks/bench_filters.py [--quick] [--out bench.json]

* ``filters``: filter steps per second over 20 s at 100 Hz (2000 steps) of C2 with the full model
  (10 states) augmented by the six rigid derivatives (16 augmented states, 3 outputs): ``ekf``
  (exact-discretization propagation, and RK4), ``ukf`` (33 sigma points, batched exact
  propagation), each as ``fit()`` wall time over the record (statistics and result included),
  against a *plain filterpy loop* measured in the same process: ``ExtendedKalmanFilter`` with
  constant 16 x 16 ``F`` and 3 x 16 ``H`` (``predict()``/``update()`` only, nothing else), i.e.
  the cost floor of filterpy's own arithmetic per step. ``ratio_to_plain`` = aeframe's time per
  step / the plain loop's.
* ``fourier``: the finite Fourier transform (cubic end-corrected) of a 10-minute 100 Hz record
  (60 000 samples, 4 channels) at 500 uniformly spaced frequencies in 0.1..30 rad/s, by the direct
  blocked matrix product and by the chirp z-transform, with their largest relative difference, and
  the naive one-matrix evaluation (the n_freq x N exponential matrix built at once) as a baseline.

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
from aeframe.signals import fourier


def _best(fn, repeat: int) -> float:
    """Best-of-``repeat`` wall time of ``fn()`` (the least disturbed run on a shared machine)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def plain_filterpy_loop(z: np.ndarray, L: int) -> None:
    from filterpy.kalman import ExtendedKalmanFilter

    rng = np.random.default_rng(0)
    F = np.eye(L) + 1e-3 * rng.standard_normal((L, L))
    H = rng.standard_normal((z.shape[1], L))
    f = ExtendedKalmanFilter(dim_x=L, dim_z=z.shape[1])
    f.F, f.Q, f.R, f.P = F, 1e-8 * np.eye(L), 1e-4 * np.eye(z.shape[1]), np.eye(L)

    def hj(x):
        return H

    def hx(x):
        return H @ x

    for zk in z:
        f.update(zk[:, None], hj, hx)
        f.predict()


def bench_filters(repeat: int) -> dict:
    data = aeframe.get_datasource(
        "simulated-time", aircraft="c2", model="full", sample_rate=100.0, duration=20.0,
        input=[{"kind": "3211", "amplitude": 0.01, "unit_time": 0.4, "delay": 1.0},
               {"kind": "multisine", "amplitude": 0.01, "omega_min": 0.5, "omega_max": 30.0,
                "duration": 10.0}],
        noise_snr=20.0, seed=3).load()
    n = data.n_samples
    truth = aeframe.get_model("full", "c2").theta0
    start = dict(zip(aeframe.RIGID_DERIVATIVES, 1.1 * truth, strict=True))
    L = aeframe.get_model("full", "c2").statespace().A.shape[0] + truth.size
    plain = _best(lambda: plain_filterpy_loop(data.outputs, L), repeat) / n
    out: dict = {"steps": n, "augmented_states": L, "outputs": data.outputs.shape[1],
                 "plain_filterpy_us_per_step": 1e6 * plain}
    cases = [("ekf", {"propagation": "expm"}), ("ekf", {"propagation": "rk4"}),
             ("ukf", {"propagation": "expm"})]
    for name, settings in cases:
        est = aeframe.get_estimator(name, initial_std=0.3, **settings)

        def fit(est=est):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", EstimationWarning)
                return est.fit(aeframe.get_model("full", "c2", values=start), data)

        r = fit()                                     # warm imports and caches
        t = _best(fit, repeat) / n
        out[f"{name}_{settings['propagation']}"] = {
            "us_per_step": 1e6 * t, "steps_per_s": 1.0 / t, "ratio_to_plain": t / plain,
            "max_abs_z_vs_truth": float(np.max(np.abs((r.theta - truth)
                                                      / np.sqrt(np.diag(r.covariance)))))}
    return out


def bench_fourier(repeat: int, minutes: float = 10.0) -> dict:
    dt = 0.01
    n = int(round(minutes * 60 / dt))
    rng = np.random.default_rng(1)
    x = np.cumsum(rng.standard_normal((n, 4)), axis=0) * 1e-3        # 4 smooth-ish channels
    omega = np.linspace(0.1, 30.0, 500)
    res = {}
    for method in ("direct", "czt"):
        res[method] = fourier.fourier_transform(x, dt, omega, "cubic", method)
    t_direct = _best(lambda: fourier.fourier_transform(x, dt, omega, "cubic", "direct"), repeat)
    t_czt = _best(lambda: fourier.fourier_transform(x, dt, omega, "cubic", "czt"), repeat)

    def naive():
        return np.exp(-1j * np.outer(omega, np.arange(n) * dt)) @ x

    t_naive = _best(naive, 1)
    S = fourier.dft_sum(x, dt, omega, "direct")
    return {"samples": n, "channels": 4, "frequencies": omega.size,
            "direct_s": t_direct, "czt_s": t_czt, "naive_full_matrix_s": t_naive,
            "direct_over_czt": t_direct / t_czt, "naive_over_direct": t_naive / t_direct,
            "czt_vs_direct_max_rel_diff": float(np.max(np.abs(res["czt"] - res["direct"]))
                                                / np.max(np.abs(res["direct"]))),
            "direct_vs_naive_sum_max_rel_diff": float(np.max(np.abs(S - naive()))
                                                      / np.max(np.abs(S)))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="one repeat, a 2-minute record")
    p.add_argument("--out", type=Path, default=None, help="write the JSON here too")
    args = p.parse_args(argv)
    repeat = 1 if args.quick else 3
    result = {"filters": bench_filters(repeat),
              "fourier": bench_fourier(repeat, 2.0 if args.quick else 10.0)}
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
