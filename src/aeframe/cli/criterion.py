"""``aeframe criterion``: when is a rigid estimation model adequate?"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..studies.criterion import flexibility_criterion


def add_arguments_criterion(p: argparse.ArgumentParser) -> None:
    p.add_argument("aircraft", help="built-in aircraft (c2, c3) or an aircraft TOML path")
    p.add_argument("--noise", type=float, default=0.05,
                   help="relative noise of the simulated responses (default 0.05 = 5 %% of RMS)")
    p.add_argument("--replicates", type=int, default=10, help="noisy replicates per sweep point")
    p.add_argument("--scales", type=float, nargs="+", default=None,
                   help="frequency scale factors of the sweep (default: 10 ... 0.4, and 1)")
    p.add_argument("--model", default="rigid", help="estimation model under test (default rigid)")
    p.add_argument("--keep", type=int, nargs="+", default=None,
                   help="modes kept by a truncated/residualized --model (1-based)")
    p.add_argument("--estimator", default="fd-mle", help="estimator (default fd-mle)")
    p.add_argument("--n-freq", type=int, default=100, help="frequencies of the simulated data")
    p.add_argument("--omega-min", type=float, default=0.5, help="lowest frequency [rad/s]")
    p.add_argument("--omega-max", type=float, default=60.0, help="highest frequency [rad/s]")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise draws")
    p.add_argument("--workers", type=int, default=None,
                   help="run the fits on a local process pool of this many workers "
                        "(default: in this process)")
    p.add_argument("--out", default=None,
                   help="directory for criterion.png, criterion.json and criterion.txt "
                        "(default: print only)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress (otherwise a bar on a terminal, a log line every 10 s "
                        "when the output is not a terminal)")


def run_criterion(args: argparse.Namespace) -> int:
    from ..core.io import ensure_output_dir
    from ..studies.executors import make_executor
    if args.out:
        ensure_output_dir(args.out)
    ex = make_executor("local", workers=args.workers) if args.workers is not None else None
    res = flexibility_criterion(
        args.aircraft, noise=args.noise, scales=args.scales, replicates=args.replicates,
        model=args.model, model_options={"keep": args.keep} if args.keep else None,
        estimator=args.estimator, seed=args.seed, executor=ex, progress=not args.no_progress,
        data_options={"n_freq": args.n_freq, "omega_min": args.omega_min,
                      "omega_max": args.omega_max})
    if ex is not None:
        ex.close()
    text = res.report()
    print(text)
    if args.out:
        from ..core.io import atomic_write_json, atomic_write_text
        out = Path(args.out)
        atomic_write_json(out / "criterion.json", res.to_dict())
        atomic_write_text(out / "criterion.txt", text + "\n")
        res.plot(out / "criterion.png")
        print(f"\nwritten: {out / 'criterion.png'}, {out / 'criterion.json'}, "
              f"{out / 'criterion.txt'}")
    return 0

