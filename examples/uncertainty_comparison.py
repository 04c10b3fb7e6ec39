"""Compare the estimation models by their parameter uncertainty, not only their bias.
==================================================================================

Noisy frequency responses of C2 and of the more flexible C3 (always generated with all four elastic
modes, as in the note) are fitted with the four estimation models -- full (case 1), truncated to
modes 1 and 2 (case 2), residualized (every mode quasi-static, the Eq. 4 model) and rigid (case 4)
-- by frequency-domain maximum likelihood (Cramér-Rao bounds) and by emcee (posteriors). For each
aircraft, model and parameter the script prints the estimate, the CRB std, the posterior std, the
error against the true value and ``|error| / posterior std``, ranks the models by PSIS-LOO, and writes
the forest plot (``forest.png``) and the posterior-predictive Bode bands of C3 (``ppc_c3.png``).

Noise: circular complex Gaussian with a standard deviation of ``--noise`` (default 5 %) of each
output's RMS response magnitude, independent at each of ``n_freq`` log-spaced frequencies from 0.1 to
100 rad/s; the noise level is known to both estimators (``noise="auto"``).

Run::

    python examples/uncertainty_comparison.py --out out/     # about two minutes
    python examples/uncertainty_comparison.py --quick        # a few seconds, short chains
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import aeframe
from aeframe import inference
from aeframe.core.errors import EstimationWarning
from aeframe.inference import diagnostics, plotting

MODELS = [("full", {}), ("truncated", {"keep": [1, 2]}), ("residualized", {}), ("rigid", {})]
AIRCRAFT = ("c2", "c3")


def mcmc_settings(quick: bool, seed: int) -> dict:
    if quick:     # short chains: enough for the picture, not for converged summaries
        return dict(nwalkers=16, max_steps=250, check_every=250, max_draws=400, seed=seed,
                    progress=False)
    return dict(seed=seed, progress=None)


def run(out: Path, quick: bool = False, noise: float = 0.05, seed: int = 1,
        save_nc: bool = False) -> dict:
    """Fit every model with both estimators on both aircraft; return the InferenceData by label."""
    n_freq = 40 if quick else 200
    results: dict[str, object] = {}
    table = []
    caught: list[str] = []
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always", EstimationWarning)
        for ac in AIRCRAFT:
            data = aeframe.get_datasource("simulated-frequency", aircraft=ac, noise_relative=noise,
                                          seed=seed, n_freq=n_freq).load()
            truth = data.metadata["true_values"]
            per_ac = {}
            for name, opts in MODELS:
                model = aeframe.get_model(name, ac, **opts)
                fd = aeframe.get_estimator("fd-mle", noise="auto").fit(model, data)
                mc = aeframe.get_estimator("mcmc", **mcmc_settings(quick, seed)).fit(model, data)
                results[f"{name} / fd-mle / {ac}"] = fd.to_inference_data(
                    model=model, data=data, n_draws=100 if quick else 500)
                results[f"{name} / mcmc / {ac}"] = mc.to_inference_data()
                per_ac[name] = mc
                for n in model.free_names:
                    err = mc.estimates[n] - truth[n]
                    table.append((ac.upper(), name, n, fd.estimates[n], fd.std[n], mc.estimates[n],
                                  mc.std[n], err, abs(err) / mc.std[n]))
            comp = diagnostics.compare_models(per_ac, warn=False)
            print(f"\nPSIS-LOO ranking of the models on {ac.upper()} (mcmc): "
                  + " > ".join(comp.ranking))
            caught += comp.warnings
        caught += [str(w.message) for w in rec]

    head = (f"{'ac':<3} {'model':<13} {'parameter':<10} {'fd-mle':>10} {'CRB std':>9} "
            f"{'post mean':>10} {'post std':>9} {'error':>9} {'|err|/std':>9}")
    print("\n" + head + "\n" + "-" * len(head))
    for ac, model, n, est, crb, pm, ps, err, z in table:
        flag = "  <- confidently wrong" if z > 3 else ""
        print(f"{ac:<3} {model:<13} {n:<10} {est:10.4f} {crb:9.4f} {pm:10.4f} {ps:9.4f} "
              f"{err:9.4f} {z:9.2f}{flag}")
    print(f"\nnoise: {100 * noise:g} % of each output's RMS response, {n_freq} frequencies, seed {seed}")
    if caught:
        print(f"{len(caught)} estimation warnings (short chains, correlated parameters, Pareto k), "
              f"e.g.: {caught[0]}")

    out.mkdir(parents=True, exist_ok=True)
    fig, _ = plotting.plot_forest(results, title="C2 and C3: four estimation models, fd-mle "
                                  "(Gaussian approx.) and mcmc; numbers: |error| / sd")
    fig.savefig(out / "forest.png", dpi=130)
    fig, _ = plotting.plot_ppc({k: v for k, v in results.items()
                                if k.endswith("mcmc / c3") and k.split(" /")[0] in ("full", "rigid")})
    fig.savefig(out / "ppc_c3.png", dpi=110)
    if save_nc:
        for label, idata in results.items():
            inference.save_netcdf(idata, out / (label.replace(" / ", "_") + ".nc"))
    print(f"wrote {out / 'forest.png'} and {out / 'ppc_c3.png'}")
    return results


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    p.add_argument("--out", type=Path, default=Path("uncertainty_comparison_out"),
                   help="output directory (figures, optional .nc files)")
    p.add_argument("--quick", action="store_true", help="short chains, 40 frequencies")
    p.add_argument("--noise", type=float, default=0.05, help="relative noise std (0.05 = 5 %%)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--save-nc", action="store_true", help="also write every InferenceData (.nc)")
    args = p.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    run(args.out, args.quick, args.noise, args.seed, args.save_nc)
    return 0


if __name__ == "__main__":
    # exit only on failure: the documentation gallery runs this file in its own process
    if (status := main()) != 0:
        sys.exit(status)
