"""A simulated flight test of C2 in the time domain, estimated four ways.
======================================================================

C2 (all four elastic modes) flies a 3-2-1-1 elevator input followed by a Schroeder-phased
multisine (0.5 to 30 rad/s); alpha, q and a_z are recorded with white sensor noise (amplitude SNR
20 per channel) and seeded. The rigid short-period derivatives are then estimated with the rigid
and the full estimation model by

* ``ekf`` and ``ukf``: Kalman filters on the parameter-augmented state (time domain),
* ``fd-mle``: maximum likelihood on the record's Fourier transform (output error in the frequency
  domain: the empirical transfer function weighted by ``|U|``),
* ``mcmc``: emcee posterior on the same Fourier transform (when the plugin is importable),

every estimator starting from the same a priori values (the truth plus 10 %). The script prints
one table (estimate ± std per parameter, model and estimator, and ``|error| / std``) and writes one
forest plot (``forest.png``) to ``--out``.

Run::

    python examples/time_domain.py --out out/      # 100 Hz, 30 s multisine: about 30 s
    python examples/time_domain.py --quick         # 50 Hz, 12 s multisine, short chains
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

import aeframe
from aeframe.core.errors import AeframeError, EstimationWarning, PluginError

MODELS = ("rigid", "full")
ESTIMATORS = ("fd-mle", "ekf", "ukf", "mcmc")


def flight_test(quick: bool, seed: int) -> aeframe.TimeSeriesData:
    """The simulated record: 3-2-1-1 then multisine, sensor noise."""
    maneuver = [
        {"kind": "3211", "amplitude": 0.01, "unit_time": 0.4, "delay": 1.0, "rest": 4.0},
        {"kind": "multisine", "amplitude": 0.01, "omega_min": 0.5, "omega_max": 30.0,
         "duration": 12.0 if quick else 30.0, "rest": 10.0},
    ]
    return aeframe.get_datasource(
        "simulated-time", aircraft="c2", model="full", input=maneuver,
        sample_rate=50.0 if quick else 100.0, noise_snr={"alpha": 20, "q": 20, "a_z": 20},
        seed=seed).load()


def settings(name: str, quick: bool, seed: int) -> dict:
    if name == "mcmc":
        if quick:      # short chains: a picture, not converged summaries
            return dict(nwalkers=16, max_steps=300, check_every=300, max_draws=400, seed=seed,
                        progress=False)
        return dict(seed=seed, progress=False)
    if name in ("ekf", "ukf"):
        return dict(initial_std=0.3)
    return {}


def mcmc_available() -> str:
    """'' if the mcmc plugin loads, else the reason it does not."""
    try:
        aeframe.get_estimator("mcmc")
    except (PluginError, ImportError) as exc:
        return str(exc).splitlines()[0]
    return ""


def run(out: Path | None, quick: bool = False, seed: int = 1) -> dict:
    data = flight_test(quick, seed)
    ac = aeframe.load_aircraft("c2")
    truth = {n: ac.derivatives[n] for n in aeframe.RIGID_DERIVATIVES}
    eq4 = aeframe.equivalent_derivatives(ac)
    start = {n: 1.1 * v for n, v in truth.items()}
    why_not = mcmc_available()
    estimators = [e for e in ESTIMATORS if e != "mcmc" or not why_not]
    print(f"C2 flight test: {data.t[-1]:.1f} s at {1 / data.dt:g} Hz, outputs {data.output_names}, "
          f"sensor noise std {np.round(data.noise_std, 5).tolist()}")
    if why_not:
        print(f"mcmc is unavailable ({why_not}); running the others")
    results, idatas, caught = {}, {}, []
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always", EstimationWarning)
        for m in MODELS:
            for e in estimators:
                model = aeframe.get_model(m, ac, values=start)
                try:
                    r = aeframe.get_estimator(e, **settings(e, quick, seed)).fit(model, data)
                except AeframeError as exc:          # report and go on with the others
                    print(f"{e} on {m} failed: {exc}")
                    continue
                results[(m, e)] = r
                idatas[f"{m} / {e}"] = r.to_inference_data(true_values=truth, eq4_prediction=eq4)
        caught = [str(w.message) for w in rec]

    cols = [e for e in estimators if any((m, e) in results for m in MODELS)]
    head = f"{'parameter':<10} {'model':<6} {'true':>8} " + " ".join(f"{e:>24}" for e in cols)
    print("\nestimate ± std  [|error| / std]\n" + head + "\n" + "-" * len(head))
    for n in aeframe.RIGID_DERIVATIVES:
        for m in MODELS:
            cells = []
            for e in cols:
                r = results.get((m, e))
                if r is None:
                    cells.append(f"{'-':>24}")
                    continue
                est, sd = r.estimates[n], r.std[n]
                cells.append(f"{est:9.4f} ± {sd:7.4f} [{abs(est - truth[n]) / sd:4.1f}]")
            print(f"{n:<10} {m:<6} {truth[n]:8.4f} " + " ".join(cells))
    print("\nEq. (4) prediction of what a rigid model estimates: "
          + ", ".join(f"{k} {v:.4f}" for k, v in eq4.items()))
    if caught:
        print(f"{len(caught)} estimation warnings (model mismatch of the rigid model, short chains), "
              f"e.g.: {caught[0][:160]}")

    if out is not None and idatas:
        out.mkdir(parents=True, exist_ok=True)
        fig = forest(idatas, truth)
        fig.savefig(out / "forest.png", dpi=130)
        print(f"wrote {out / 'forest.png'}")
    return results


def forest(idatas: dict, truth: dict):
    """aeframe's forest plot when available, else a plain errorbar forest."""
    try:
        from aeframe.inference import plotting
        plot_forest = plotting.plot_forest
    except (ImportError, AttributeError):
        plot_forest = None
    if plot_forest is not None:
        fig, _ = plot_forest(idatas, title="C2 simulated flight test: rigid and full models, four "
                             "estimators; numbers: |error| / sd")
        return fig
    import matplotlib.pyplot as plt

    from aeframe import inference
    names = list(aeframe.RIGID_DERIVATIVES)
    fig, axes = plt.subplots(2, 3, figsize=(12, 6), sharey=True)
    labels = list(idatas)
    for a, n in zip(axes.ravel(), names, strict=True):
        for i, lab in enumerate(labels):
            x = inference.posterior_draws(idatas[lab], [n])[n].ravel()
            a.errorbar(x.mean(), i, xerr=2 * x.std(), fmt="o", capsize=3)
        a.axvline(truth[n], color="k")
        a.set_title(n)
        a.set_yticks(range(len(labels)), labels)
    fig.tight_layout()
    return fig


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    p.add_argument("--out", type=Path, default=None, help="directory for forest.png")
    p.add_argument("--quick", action="store_true", help="50 Hz, short multisine, short chains")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    run(args.out, args.quick, args.seed)
    return 0


if __name__ == "__main__":
    # exit only on failure: the documentation gallery runs this file in its own process
    if (status := main()) != 0:
        sys.exit(status)
