"""The note's Table 1 and Fig. 1, recomputed: ``aeframe table1 [--out DIR]``.

Data: noise-free frequency responses of the full four-mode aircraft (C2 and C3) on a log grid.
Estimator: ``fd-mle`` (frequency-domain maximum likelihood, output error). Estimation models: case 1 all
four modes (``full``), case 2 modes 1 and 2 (``truncated keep=[1, 2]``), case 3 mode 1
(``truncated keep=[1]``), case 4 no modes (``rigid``); and, beyond the note, the all-quasi-static
``residualized`` model. Only the six rigid derivatives are estimated; the modal data of included modes are
taken as known. The Eq. (4) columns are
:func:`aeframe.aero.equations.equivalent_derivatives` (all modes folded in).

Everything goes through the public plugin interfaces (``get_datasource``, ``get_model``,
``get_estimator``), exactly as a third party would use them.
"""

from __future__ import annotations

import csv
import io
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..aero.aircraft import load_aircraft
from ..aero.equations import equivalent_derivatives
from ..core.data import FrequencyResponseData, frequency_grid
from ..core.errors import EstimationWarning
from ..core.io import atomic_write
from ..core.parameters import RIGID_DERIVATIVES
from ..core.registry import get_datasource, get_estimator, get_model
from ..core.result import EstimationResult

#: frequency grid of the study, rad/s (the note does not state its grid; Fig. 1 spans about 1-100 rad/s)
OMEGA_MIN, OMEGA_MAX, N_FREQ = 0.5, 50.0, 200


#: the note's Table 1, with each value's own sign (the note prints ``-Cz_alpha, Cz_q, -Cz_delta,
#: -Cm_...``; ``Cz_q`` lost its minus sign in the OCR: the aircraft's ``Cz_q`` is -14.70 in the
#: usual convention)
PAPER: dict[str, dict[str, float]] = {
    "true": {"Cz_alpha": -2.922, "Cz_q": -14.700, "Cz_delta": -0.435,
             "Cm_alpha": -1.660, "Cm_q": -34.750, "Cm_delta": -2.578},
    "all_modes_C2": {"Cz_alpha": -2.922, "Cz_q": -14.700, "Cz_delta": -0.435,
                     "Cm_alpha": -1.660, "Cm_q": -34.750, "Cm_delta": -2.578},
    "modes_1_2_C2": {"Cz_alpha": -2.916, "Cz_q": -14.86, "Cz_delta": -0.420,
                     "Cm_alpha": -1.649, "Cm_q": -34.68, "Cm_delta": -2.558},
    "mode_1_C2": {"Cz_alpha": -2.924, "Cz_q": -13.63, "Cz_delta": -0.579,
                  "Cm_alpha": -1.652, "Cm_q": -34.77, "Cm_delta": -2.554},
    "rigid_C2": {"Cz_alpha": -2.719, "Cz_q": -15.79, "Cz_delta": -0.392,
                 "Cm_alpha": -1.421, "Cm_q": -31.82, "Cm_delta": -2.349},
    "rigid_C3": {"Cz_alpha": -2.250, "Cz_q": -7.77, "Cz_delta": -0.059,
                 "Cm_alpha": -0.580, "Cm_q": -26.21, "Cm_delta": -1.595},
    "eq4_C2": {"Cz_alpha": -2.710, "Cz_q": -16.04, "Cz_delta": -0.252,
               "Cm_alpha": -1.424, "Cm_q": -33.24, "Cm_delta": -2.375},
    "eq4_C3": {"Cz_alpha": -1.995, "Cz_q": -8.79, "Cz_delta": 0.363,
               "Cm_alpha": -0.631, "Cm_q": -28.17, "Cm_delta": -1.688},
}


#: estimated columns: column -> (aircraft, model, model options, note's description)
CASES: dict[str, tuple[str, str, dict, str]] = {
    "all_modes_C2": ("c2", "full", {}, "case 1: all modes included (C2)"),
    "modes_1_2_C2": ("c2", "truncated", {"keep": [1, 2]}, "case 2: modes 1 and 2 included (C2)"),
    "mode_1_C2": ("c2", "truncated", {"keep": [1]}, "case 3: mode 1 included (C2)"),
    "rigid_C2": ("c2", "rigid", {}, "case 4: all modes neglected (C2)"),
    "rigid_C3": ("c3", "rigid", {}, "case 4: all modes neglected (C3)"),
    "residualized_C2": ("c2", "residualized", {}, "all modes quasi-static (C2), not in the note"),
    "residualized_C3": ("c3", "residualized", {}, "all modes quasi-static (C3), not in the note"),
}


COLUMNS = ["true", "all_modes_C2", "modes_1_2_C2", "mode_1_C2", "rigid_C2", "rigid_C3", "eq4_C2", "eq4_C3"]


LABELS = {"true": "True", "all_modes_C2": "All modes C2", "modes_1_2_C2": "Modes 1+2 C2",
          "mode_1_C2": "Mode 1 C2", "rigid_C2": "None C2", "rigid_C3": "None C3",
          "eq4_C2": "Eq.(4) C2", "eq4_C3": "Eq.(4) C3"}


@dataclass
class Table1:
    """aeframe's Table 1: values per column and parameter, CRB std of the estimated columns."""

    values: dict[str, dict[str, float]]
    std: dict[str, dict[str, float]]
    omega: np.ndarray
    data: dict[str, FrequencyResponseData] = field(default_factory=dict)   # by aircraft
    results: dict[str, EstimationResult] = field(default_factory=dict)      # by column
    seconds: float = 0.0

    def error_percent(self, column: str, parameter: str) -> float:
        t = self.values["true"][parameter]
        return 100.0 * (self.values[column][parameter] - t) / abs(t)

    # -- outputs --------------------------------------------------------------------------------
    def to_csv(self) -> str:
        extra = [f"{c}_std" for c in CASES if c in self.std] + ["residualized_C2", "residualized_C3"]
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["parameter", *COLUMNS, *extra])
        for p in RIGID_DERIVATIVES:
            row = [p] + [f"{self.values[c][p]:.6g}" for c in COLUMNS]
            row += [f"{self.std[c][p]:.3g}" for c in CASES if c in self.std]
            row += [f"{self.values[c][p]:.6g}" for c in ("residualized_C2", "residualized_C3")]
            w.writerow(row)
        return buf.getvalue()

    def to_text(self, markdown: bool = False) -> str:
        """The note's layout: aeframe's value, % error, and the paper's value beneath/beside it."""
        head = ["parameter"] + [LABELS[c] for c in COLUMNS]
        rows = []
        for p in RIGID_DERIVATIVES:
            cells = [p]
            for c in COLUMNS:
                v = self.values[c][p]
                pv = PAPER[c][p]
                if c in ("true",):
                    cells.append(f"{v:.3f}")
                    continue
                err = self.error_percent(c, p)
                err = 0.0 if abs(err) < 0.05 else err     # no '-0.0%' for an exact recovery
                cells.append(f"{v:.3f} ({err:+.1f}%) [{pv:.3f}]")
            rows.append(cells)
        if markdown:
            lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
            lines += ["| " + " | ".join(r) + " |" for r in rows]
            return "\n".join(lines)
        widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
        fmt = "  ".join(f"{{:<{w}}}" if i == 0 else f"{{:>{w}}}" for i, w in enumerate(widths))
        return "\n".join([fmt.format(*head)] + [fmt.format(*r) for r in rows])

    def figure(self, path: Path | None = None):
        """The note's Fig. 1: Bode plots of alpha/delta, q/delta, a_z/delta, true vs. cases 1-4 (C2)."""
        from ..inference.plotting import bode

        true = self.data["c2"]
        sets, labels = [true], ["true (all modes)"]
        # the true curve wide and light underneath, case 1 (which matches it to 1e-6) dashed on
        # top, so both stay visible where they coincide
        styles: list[dict[str, Any]] = [{"color": "0.55", "lw": 5.0, "alpha": 0.6, "zorder": 1,
                                         "solid_capstyle": "butt"}]
        for col, lab, sty in (("all_modes_C2", "case 1: all modes",
                               {"ls": (0, (5, 3)), "color": "C0", "lw": 1.4, "zorder": 3}),
                              ("modes_1_2_C2", "case 2: modes 1, 2", {"color": "C1"}),
                              ("mode_1_C2", "case 3: mode 1", {"color": "C2"}),
                              ("rigid_C2", "case 4: rigid", {"color": "C3", "ls": ":"})):
            pred = self.results[col].predicted
            if pred is None:       # fd-mle always sets it; a result without cannot be drawn
                raise ValueError(f"the {col} result carries no predicted response")
            sets.append(FrequencyResponseData(pred.omega, pred.response, pred.output_names,
                                              pred.input_names, true.output_units, true.input_units))
            labels.append(lab)
            styles.append(sty)
        fig, _ = bode(sets, labels=labels, styles=styles,
                      title="Fig. 1 (aeframe): true and estimated responses, configuration C2")
        if path is not None:
            atomic_write(path, lambda p: fig.savefig(p, dpi=120, format="png"))
        return fig


def compute_table1(omega: np.ndarray | None = None) -> Table1:
    """Recompute Table 1 on the shipped example aircraft (see the module docstring)."""
    t0 = time.perf_counter()
    w = frequency_grid(OMEGA_MIN, OMEGA_MAX, N_FREQ) if omega is None else omega
    data = {ac: get_datasource("simulated-frequency", aircraft=ac, model="full", omega=w).load()
            for ac in ("c2", "c3")}
    est = get_estimator("fd-mle")
    values = {"true": dict(load_aircraft("c2").derivatives)}
    std, results = {}, {}
    for col, (ac, model, opts, _) in CASES.items():
        with warnings.catch_warnings():
            # strongly correlated pairs are expected for mismatched models; the CRB column shows it
            warnings.simplefilter("ignore", EstimationWarning)
            res = est.fit(get_model(model, ac, **opts), data[ac])
        results[col] = res
        values[col] = res.estimates
        std[col] = res.std
    for ac in ("c2", "c3"):
        values[f"eq4_{ac.upper()}"] = equivalent_derivatives(load_aircraft(ac))
    return Table1(values=values, std=std, omega=w, data=data, results=results,
                  seconds=time.perf_counter() - t0)

