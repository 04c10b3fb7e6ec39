"""Kalman-filter and Fourier-transform speed.

    .venv/bin/python benchmarks/bench_filters.py [--quick] [--repeat N] [--out bench.json]
                                                 [--only filters|fourier] [--timer wall|cpu]

* ``filters``: time per step over 20 s at 100 Hz (2000 steps) of C2 with the full model (10
  states) augmented by the six rigid derivatives (16 augmented states, 3 outputs). aeframe's
  ``ekf`` (exact propagation, and RK4) and ``ukf`` (33 sigma points) are timed as ``fit()`` wall
  time over the record (statistics and result included, known noise: one filter pass), against
  three peers measured **in the same process, interleaved with aeframe's runs** (each repeat runs
  every case once, in turn; the best repeat of each is reported):

  - ``user_loop``: the plain filterpy EKF loop a user writes with aeframe's public model API:
    ``model.statespace(theta)`` and ``model.statespace_jacobian(theta)`` at the current estimate
    (one cached evaluation per new theta), the transition by ``scipy.linalg.expm`` of
    ``h [[A, G, B], [0, 0, 0], [0, 0, 0]]`` (G = sum_k (dA_k x + dB_k u) e_k^T gives the
    parameter block; two half steps h = dt/2 for the record's mid-interval hold), the analytic
    measurement Jacobian ``[C, dC x + dD u]``, filterpy's
    ``update(z, HJacobian, Hx)`` and ``predict()`` with the mean set to the exact one. This is the
    issue's peer: ``ratio_to_user_loop`` = its time per step / aeframe's (> 1: aeframe faster).
  - ``lean_user_loop``: the same loop with the model's matrices evaluated affinely from
    precomputed derivatives (no model call per step): the best a user does without aeframe;
    ``ratio_to_lean_user_loop``.
  - ``filterpy_floor``: filterpy's own ``update()``/``predict()`` alone with constant (stable)
    16 x 16 ``F`` and 3 x 16 ``H``: the per-step cost of filterpy's Python, which any filter built
    on it pays; ``ratio_to_floor`` = aeframe's time / the floor's (>= 1; issue 19's target for
    ``ekf_expm``: <= 2, ``meets_target_floor``).
  - ``ukf_filterpy_floor``: the same for filterpy's ``UnscentedKalmanFilter`` (33 sigma points,
    linear ``fx``/``hx``): the ``ukf`` cases' ``ratio_to_floor`` is against this one.

  Each case also reports the largest |theta - truth| / std of its estimate.
* ``fourier``: the finite Fourier transform (cubic end-corrected) of a 10-minute 100 Hz record
  (60 000 samples, 4 channels) at 500 uniformly spaced frequencies in 0.1..30 rad/s, by the direct
  blocked matrix product and by the chirp z-transform, with their largest relative difference, and
  the naive one-matrix evaluation (the n_freq x N exponential matrix built at once) as a baseline.
* ``machine``: versions, CPU count, ``OPENBLAS_NUM_THREADS``, load average before and after.

Timings are wall-clock on a possibly shared 2-core machine (``--timer cpu``: CPU time of the
measuring thread, ``time.thread_time``, for a machine whose cores are oversubscribed, where wall
time mostly measures the scheduler): compare the ratios. ``timer`` in the JSON says which.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import warnings
from pathlib import Path

import numpy as np
import scipy
import scipy.linalg

import aeframe
from aeframe.core.errors import EstimationWarning
from aeframe.signals import fourier

RECORD = {"aircraft": "c2", "model": "full", "sample_rate": 100.0, "duration": 20.0,
          "input": [{"kind": "3211", "amplitude": 0.01, "unit_time": 0.4, "delay": 1.0},
                    {"kind": "multisine", "amplitude": 0.01, "omega_min": 0.5, "omega_max": 30.0,
                     "duration": 10.0}],
          "noise_snr": 20.0, "seed": 3}


#: the clock of every measurement: ``time.perf_counter`` (wall) or, with ``--timer cpu``,
#: ``time.thread_time``
TIMER = time.perf_counter


def _timed(fn) -> tuple[float, object]:
    t0 = TIMER()
    out = fn()
    return TIMER() - t0, out


def filterpy_floor(z: np.ndarray, L: int) -> None:
    """filterpy's EKF update/predict with constant, stable F and H: nothing else per step."""
    from filterpy.kalman import ExtendedKalmanFilter

    rng = np.random.default_rng(0)
    F = scipy.linalg.expm(0.01 * (rng.standard_normal((L, L)) - 3 * np.eye(L)))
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


def ukf_filterpy_floor(z: np.ndarray, L: int) -> None:
    """filterpy's ``UnscentedKalmanFilter`` (``MerweScaledSigmaPoints``, 2L + 1 points) with a
    constant, stable linear ``fx`` and ``hx``: filterpy's own per-step Python (its loops over the
    sigma points in ``predict``, ``update``, ``cross_variance`` and the sigma points), which any
    unscented filter built on it pays."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    rng = np.random.default_rng(0)
    F = scipy.linalg.expm(0.01 * (rng.standard_normal((L, L)) - 3 * np.eye(L)))
    H = rng.standard_normal((z.shape[1], L))
    f = UnscentedKalmanFilter(dim_x=L, dim_z=z.shape[1], dt=0.01, hx=lambda x: H @ x,
                              fx=lambda x, dt: F @ x,
                              points=MerweScaledSigmaPoints(L, alpha=1.0, beta=2.0, kappa=0.0))
    f.Q, f.R, f.P = 1e-8 * np.eye(L), 1e-4 * np.eye(z.shape[1]), np.eye(L)
    for zk in z:
        f.predict()
        f.update(zk)


def user_loop(model, data, P0: np.ndarray, R: np.ndarray, lean: bool) -> np.ndarray:
    """The plain filterpy EKF loop a user writes (see the module docstring); returns the final
    parameters and their std."""
    from filterpy.kalman import ExtendedKalmanFilter

    theta0 = np.asarray(model.theta0, dtype=float)
    ss0 = model.statespace(theta0)
    ns, nu, k = ss0.A.shape[0], ss0.B.shape[1], theta0.size
    L = ns + k
    dA, dB, dC, dD = model.statespace_jacobian(theta0)
    base = [np.asarray(m) for m in (ss0.A, ss0.B, ss0.C, ss0.D)]
    cache: dict = {}

    def mats(th):
        key = th.tobytes()
        if key not in cache:
            cache.clear()
            if lean:
                d = th - theta0
                cache[key] = (base[0] + np.tensordot(d, dA, 1), base[1] + np.tensordot(d, dB, 1),
                              base[2] + np.tensordot(d, dC, 1), base[3] + np.tensordot(d, dD, 1),
                              (dA, dB, dC, dD))
            else:
                ss = model.statespace(th)
                cache[key] = (ss.A, ss.B, ss.C, ss.D, model.statespace_jacobian(th))
        return cache[key]

    def hx(z, u):
        A, B, C, D, _ = mats(z[ns:, 0])
        return (C @ z[:ns, 0] + D @ u)[:, None]

    def hj(z, u):
        A, B, C, D, (_, _, jC, jD) = mats(z[ns:, 0])
        x = z[:ns, 0]
        return np.hstack([C, (np.einsum("kij,j->ik", jC, x) + np.einsum("kij,j->ik", jD, u))])

    f = ExtendedKalmanFilter(dim_x=L, dim_z=R.shape[0])
    f.x = np.r_[np.zeros(ns), theta0][:, None]
    f.x[:2, 0] = data.outputs[0, :2]
    f.P, f.R, f.Q = P0.copy(), R, np.zeros((L, L))
    y, u, dt = data.outputs, data.inputs, data.dt
    M = np.zeros((ns + k + nu, ns + k + nu))
    h = 0.5 * dt                     # the record's input changes halfway between samples
    for n in range(y.shape[0]):
        f.update(y[n][:, None], hj, hx, args=(u[n],), hx_args=(u[n],))
        if n == y.shape[0] - 1:
            break
        z = f.x[:, 0]
        x, th = z[:ns], z[ns:]
        A, B, _, _, (jA, jB, _, _) = mats(th)
        ubar = 0.5 * (u[n] + u[n + 1])
        M[:ns, :ns] = A * h
        M[:ns, ns:ns + k] = (np.einsum("kij,j->ik", jA, x) + np.einsum("kij,j->ik", jB, ubar)) * h
        M[:ns, ns + k:] = B * h
        E = scipy.linalg.expm(M)
        Phi, Psi, Gam = E[:ns, :ns], E[:ns, ns:ns + k], E[:ns, ns + k:]
        F = np.eye(L)
        F[:ns, :ns], F[:ns, ns:] = Phi @ Phi, Phi @ Psi + Psi      # two half steps
        f.F = F
        f.predict()
        f.x[:ns, 0] = Phi @ (Phi @ x + Gam @ u[n]) + Gam @ u[n + 1]
    return np.r_[f.x[ns:, 0], np.sqrt(np.diag(f.P)[ns:])]


def bench_filters(repeat: int) -> dict:
    data = aeframe.get_datasource("simulated-time", **RECORD).load()
    n = data.n_samples
    truth = aeframe.get_model("full", "c2").theta0
    start = dict(zip(aeframe.RIGID_DERIVATIVES, 1.1 * truth, strict=True))
    ns = aeframe.get_model("full", "c2").statespace().A.shape[0]
    L = ns + truth.size
    sig = np.asarray(data.noise_std, dtype=float)
    P0 = np.diag(np.r_[np.full(ns, 1e-12), (0.3 * 1.1 * truth) ** 2])
    P0[0, 0], P0[1, 1] = sig[0] ** 2, sig[1] ** 2
    R = np.diag(sig**2)

    cases = {
        "ekf_expm": ("ekf", {"propagation": "expm"}),
        "ekf_rk4": ("ekf", {"propagation": "rk4"}),
        "ukf_expm": ("ukf", {"propagation": "expm"}),
    }

    def fit(name, settings):
        est = aeframe.get_estimator(name, initial_std=0.3, **settings)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", EstimationWarning)
            return est.fit(aeframe.get_model("full", "c2", values=start), data)

    runs = {
        "filterpy_floor": lambda: filterpy_floor(data.outputs, L),
        "ukf_filterpy_floor": lambda: ukf_filterpy_floor(data.outputs, L),
        "user_loop": lambda: user_loop(aeframe.get_model("full", "c2", values=start), data, P0, R,
                                       lean=False),
        "lean_user_loop": lambda: user_loop(aeframe.get_model("full", "c2", values=start), data,
                                            P0, R, lean=True),
        **{key: (lambda name=name, st=st: fit(name, st)) for key, (name, st) in cases.items()},
    }
    best = {key: np.inf for key in runs}
    outs: dict = {}
    for key, fn in runs.items():                  # warm imports and caches
        outs[key] = fn()
    for _ in range(repeat):                       # interleaved: every case once per repeat
        for key, fn in runs.items():
            t, _ = _timed(fn)
            best[key] = min(best[key], t / n)
    out: dict = {"steps": n, "augmented_states": L, "outputs": data.outputs.shape[1],
                 "repeats": repeat, "us_per_step": {key: 1e6 * v for key, v in best.items()}}
    for key in ("user_loop", "lean_user_loop"):
        th, sd = np.split(outs[key], 2)
        out[key] = {"us_per_step": 1e6 * best[key],
                    "max_abs_z_vs_truth": float(np.max(np.abs((th - truth) / sd)))}
    out["filterpy_floor"] = {"us_per_step": 1e6 * best["filterpy_floor"]}
    out["ukf_filterpy_floor"] = {"us_per_step": 1e6 * best["ukf_filterpy_floor"]}
    for key in cases:
        r = outs[key]
        t = best[key]
        out[key] = {
            "us_per_step": 1e6 * t, "steps_per_s": 1.0 / t,
            "ratio_to_user_loop": best["user_loop"] / t,
            "ratio_to_lean_user_loop": best["lean_user_loop"] / t,
            "ratio_to_floor": t / best["ukf_filterpy_floor" if key.startswith("ukf")
                                      else "filterpy_floor"],
            "jacobian_updates": r.info.get("jacobian_updates"),
            "max_abs_z_vs_truth": float(np.max(np.abs((r.theta - truth)
                                                      / np.sqrt(np.diag(r.covariance)))))}
    out["target"] = "ekf_expm ratio_to_user_loop >= 3"
    out["meets_target"] = bool(out["ekf_expm"]["ratio_to_user_loop"] >= 3)
    # issue 19: the ekf per step within twice filterpy's own predict/update floor
    out["target_floor"] = "ekf_expm ratio_to_floor <= 2"
    out["meets_target_floor"] = bool(out["ekf_expm"]["ratio_to_floor"] <= 2)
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
    t_direct = min(_timed(lambda: fourier.fourier_transform(x, dt, omega, "cubic", "direct"))[0]
                   for _ in range(repeat))
    t_czt = min(_timed(lambda: fourier.fourier_transform(x, dt, omega, "cubic", "czt"))[0]
                for _ in range(repeat))

    def naive():
        return np.exp(-1j * np.outer(omega, np.arange(n) * dt)) @ x

    t_naive = _timed(naive)[0]
    S = fourier.dft_sum(x, dt, omega, "direct")
    return {"samples": n, "channels": 4, "frequencies": omega.size,
            "direct_s": t_direct, "czt_s": t_czt, "naive_full_matrix_s": t_naive,
            "direct_over_czt": t_direct / t_czt, "naive_over_direct": t_naive / t_direct,
            "czt_vs_direct_max_rel_diff": float(np.max(np.abs(res["czt"] - res["direct"]))
                                                / np.max(np.abs(res["direct"]))),
            "direct_vs_naive_sum_max_rel_diff": float(np.max(np.abs(S - naive()))
                                                      / np.max(np.abs(S)))}


def machine() -> dict:
    import filterpy

    return {"python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "filterpy": getattr(filterpy, "__version__", "?"),
            "cpu_count": os.cpu_count(),
            "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="one repeat, a 2-minute Fourier record")
    p.add_argument("--repeat", type=int, default=None, help="repeats of every case (default 5)")
    p.add_argument("--out", type=Path, default=None, help="write the JSON here too")
    p.add_argument("--only", choices=("filters", "fourier"), default=None,
                   help="run one section only")
    p.add_argument("--timer", choices=("wall", "cpu"), default="wall",
                   help="wall clock (default) or CPU time of this thread (an oversubscribed machine)")
    args = p.parse_args(argv)
    global TIMER
    TIMER = time.thread_time if args.timer == "cpu" else time.perf_counter
    repeat = args.repeat or (1 if args.quick else 5)
    result: dict = {"machine": machine(), "timer": args.timer}
    if args.only in (None, "filters"):
        result["filters"] = bench_filters(repeat)
    if args.only in (None, "fourier"):
        result["fourier"] = bench_fourier(min(repeat, 3), 2.0 if args.quick else 10.0)
    result["machine"]["load_average_end"] = (list(os.getloadavg()) if hasattr(os, "getloadavg")
                                             else None)
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
