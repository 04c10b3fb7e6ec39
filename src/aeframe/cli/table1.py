"""``aeframe table1``: the note's Table 1 and Fig. 1."""

from __future__ import annotations

import argparse

from ..core.io import atomic_write_text, ensure_output_dir
from ..core.parameters import RIGID_DERIVATIVES
from ..studies.table1 import CASES, N_FREQ, OMEGA_MAX, OMEGA_MIN, compute_table1


# -- CLI ------------------------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="out", help="output directory (default: ./out)")
    p.add_argument("--no-figure", action="store_true", help="skip fig1.png")


def run(args: argparse.Namespace) -> int:
    out = ensure_output_dir(args.out)      # before minutes of estimation, not after
    tab = compute_table1()
    print("Table 1 recomputed by aeframe: estimate (% error vs true) [the note's value]")
    print(f"fd-mle on noise-free full-model responses, {N_FREQ} frequencies "
          f"{OMEGA_MIN:g}-{OMEGA_MAX:g} rad/s; Eq.(4) columns from aeframe.equivalent_derivatives\n")
    print(tab.to_text())
    print("\nBeyond the note: the residualized model (all modes quasi-static, Eq. 4 inside the model), "
          "estimate (% error vs true):")
    for cfg in ("C2", "C3"):
        col = f"residualized_{cfg}"
        print(f"  {cfg}: " + "  ".join(f"{p}={tab.values[col][p]:.3f} ({tab.error_percent(col, p):+.1f}%)"
                                       for p in RIGID_DERIVATIVES))
    print("\nCramér-Rao std of each estimate (from the residual level of the fit):")
    for col in CASES:
        print(f"  {col:<16} " + "  ".join(f"{p}={tab.std[col][p]:.2g}" for p in RIGID_DERIVATIVES))
    atomic_write_text(out / "table1.csv", tab.to_csv())
    md = ["# Table 1 recomputed by aeframe", "",
          "Each cell: aeframe's estimate (% error vs. true) [the note's value]. Signs are the derivatives' "
          "own (the note prints -Cz_alpha, Cz_q, -Cz_delta, -Cm_alpha, -Cm_q, -Cm_delta).", "",
          tab.to_text(markdown=True), ""]
    atomic_write_text(out / "table1.md", "\n".join(md))
    written = [out / "table1.csv", out / "table1.md"]
    if not args.no_figure:
        tab.figure(out / "fig1.png")
        written.append(out / "fig1.png")
    print(f"\nwrote {', '.join(str(p) for p in written)}  ({tab.seconds:.2f} s of estimation)")
    return 0

