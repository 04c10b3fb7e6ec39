#!/usr/bin/env python3
"""Table 1 and Fig. 1 of the note, recomputed on the example aircraft C2/C3.
=========================================================================

fd-mle fits the four estimation models of the note (case 1: all modes, case 2: modes 1 and 2,
case 3: mode 1, case 4: rigid) to noise-free responses of the full four-mode aircraft (200
frequencies, 0.5-50 rad/s) and prints the table beside the note's numbers; Fig. 1 overlays the
true and the estimated Bode plots of C2. This is what ``aeframe table1 --out DIR`` writes.

Run: ``python examples/table1_fig1.py [--out DIR]`` (about a second of estimation)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from aeframe.studies.table1 import compute_table1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    p.add_argument("--out", type=Path, default=None, help="directory for fig1.png (default: none)")
    args = p.parse_args(argv)
    table = compute_table1()
    print(table.to_text())
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        table.figure(args.out / "fig1.png")
        print(f"wrote {args.out / 'fig1.png'}")
    return 0


if __name__ == "__main__":
    # exit only on failure: the documentation gallery runs this file in its own process
    if (status := main()) != 0:
        sys.exit(status)
