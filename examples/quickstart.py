#!/usr/bin/env python3
"""Quick start: fit the four estimation models to noisy C3 data and register a custom model.
=========================================================================================

Prints, per model, the fd-mle estimates with their Cramér-Rao standard deviations next to the true values and
the Eq. (4) prediction, then shows a model registered from this session with ``aeframe.register``.

Run: ``python examples/quickstart.py [--aircraft c3] [--noise 0.02] [--seed 1]``
"""

from __future__ import annotations

import argparse
import sys
import warnings

import aeframe


@aeframe.register("model", "quickstart-mode1-dynamic", replace=True)
class ModeOneDynamic(aeframe.ModalModel):
    """Mode 1 with its dynamics, every other mode quasi-static, and mode 1's frequency estimated too."""

    def __init__(self, aircraft, **options):
        ac = aeframe.load_aircraft(aircraft)
        super().__init__(ac, dynamic=[1], residualized=range(2, ac.n_modes + 1), **options)
        self.free(["omega_1"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--aircraft", default="c3")
    ap.add_argument("--noise", type=float, default=0.02, help="noise, fraction of each output's RMS")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)

    ac = aeframe.load_aircraft(args.aircraft)
    data = aeframe.get_datasource("simulated-frequency", aircraft=ac, noise_relative=args.noise,
                                  seed=args.seed).load()
    eq4 = aeframe.equivalent_derivatives(ac)
    print(f"{ac.name}: F per mode = {[round(float(f), 3) for f in ac.flexibility_index()]}")
    print(f"data: full-model responses, {data.n_freq} frequencies, noise {100 * args.noise:g}% of RMS\n")
    print(f"{'model':<26}{'parameter':<10}{'estimate':>10}{'CRB std':>10}{'true':>9}{'Eq.(4)':>9}"
          f"{'|err|/std':>10}")
    fdmle = aeframe.get_estimator("fd-mle")
    for name, opts in [("full", {}), ("truncated", {"keep": [1, 2]}), ("residualized", {}),
                       ("rigid", {}), ("quickstart-mode1-dynamic", {})]:
        model = aeframe.get_model(name, ac, **opts)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", aeframe.EstimationWarning)
            res = fdmle.fit(model, data)
        label = name + (f" keep={opts['keep']}" if opts else "")
        for p in res.parameter_names:
            true = model.parameters[p].value if p not in ac.derivatives else ac.derivatives[p]
            err = abs(res.estimates[p] - true) / res.std[p]
            print(f"{label:<26}{p:<10}{res.estimates[p]:10.4f}{res.std[p]:10.4f}{true:9.3f}"
                  f"{eq4.get(p, float('nan')):9.3f}{err:10.1f}")
            label = ""
    return 0


if __name__ == "__main__":
    # exit only on failure: the documentation gallery runs this file in its own process
    if (status := main()) != 0:
        sys.exit(status)
