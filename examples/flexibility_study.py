#!/usr/bin/env python3
"""A flexibility sweep study: where the rigid and truncated models' bias outgrows their sigma.
===========================================================================================

Runs ``examples/studies/flexibility_sweep.toml`` (C2 with every in-vacuo frequency scaled from 3x
to 0.93x, two noise levels, the full, truncated and rigid models, fd-mle) with fewer replicates
than the spec's 20, then writes the study's report: ``summary.csv`` (with a ``.units.json``
sidecar), ``forest.png`` (error of the mean estimate against the reported interval, one panel per
model and parameter), ``coverage.png`` (how often the reported 90 % interval holds the truth) and
``bias_vs_flexibility.png``. The same from the command line::

    aeframe study examples/studies/flexibility_sweep.toml --out studies/sweep --replicates 3

Run: ``python examples/flexibility_study.py [--replicates 3] [--out DIR]`` (about 15 s on two
cores with 3 replicates)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from aeframe.studies.executors import make_executor
from aeframe.studies.runner import run
from aeframe.studies.spec import load_spec

# the documentation gallery runs this file without __file__, from the examples folder
HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path.cwd()
SPEC = HERE / "studies" / "flexibility_sweep.toml"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    p.add_argument("--replicates", type=int, default=3, help="replicates per condition (default: 3)")
    p.add_argument("--out", type=Path, default=None,
                   help="study directory (default: a temporary folder)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    args = p.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="aeframe-sweep-"))
    spec = load_spec(SPEC, replicates=args.replicates)
    res = run(spec, out, make_executor("local", workers=args.workers), progress=True)
    print(res.summary())
    print(f"report: {res.report}")
    return 0 if res.n_failed == 0 else 1


if __name__ == "__main__":
    # exit only on failure: the documentation gallery runs this file in its own process
    if (status := main()) != 0:
        sys.exit(status)
