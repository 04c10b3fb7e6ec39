"""The HFB-320 recording from raw file to fitted and validated longitudinal model.
================================================================================

The tutorial of ``docs/aircraft_file.md`` ("Your own recording") as a script: the record
``hfb320_1_10.asc`` (../shared/data/flight) is read through ``examples/aircraft/hfb320_channels.toml``
into aeframe's channels (V, alpha, theta, q, a_x, a_z, elevator), its trim removed; the rigid
aircraft of ``examples/aircraft/hfb320.toml`` with ``rigid_body = "longitudinal"`` (states
alpha, q, V, theta) is fitted over the whole 60 s by ``fd-mle`` (Fourier bins 0.1-8 rad/s) and
``ekf`` (no process noise, output biases: time-domain output error in effect); the moment
derivatives are compared with the book's output-error values; the fd-mle model is then flown
through the recorded elevator and compared with every measured channel (fit %, Theil's
inequality coefficient), the usual check of an identified model.

Run::

    python examples/hfb320_longitudinal.py [--data DIR] [--out DIR] [--no-ekf]

It exits with a message (status 0) when the data folder is absent.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

import aeframe
from aeframe import signals

# the documentation gallery runs this file without __file__, from the examples folder
HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path.cwd()
AIRCRAFT = HERE / "aircraft" / "hfb320.toml"
CHANNELS = HERE / "aircraft" / "hfb320_channels.toml"
#: the book's output-error estimates of this record (value, white-noise Cramer-Rao bound)
BOOK = {"Cm_alpha": (-1.002, 0.009), "Cm_q": (-27.06, 0.68), "Cm_delta": (-1.437, 0.017)}
FIXED = {"Cz_q": 0.0, "Cz_delta": 0.0}      # the book's lift model has no q or elevator term
BAND = (0.1, 8.0)


def default_data_dir() -> Path:
    for parent in HERE.parents:
        if (parent / "shared" / "data" / "flight").is_dir():
            return parent / "shared" / "data" / "flight"
    return HERE.parents[1] / "shared" / "data" / "flight"


def load(data_dir: Path) -> aeframe.TimeSeriesData:
    return aeframe.get_datasource("flight-file", path=data_dir / "hfb320_1_10.asc",
                                  channels=CHANNELS, aircraft=AIRCRAFT, trim="initial",
                                  trim_duration=1.0, band=BAND).load()


def model(dynamic_pressure: str = "measured"):
    """The record's airspeed changes by 8 % (105-113 m/s): the aerodynamic terms follow the
    recorded dynamic pressure (``"constant"``, the plain linearization, makes the moment
    derivatives ~4 % too large here; docs/aircraft_file.md)."""
    return aeframe.get_model("rigid", AIRCRAFT, rigid_body="longitudinal", fixed=list(FIXED),
                             values=FIXED, dynamic_pressure=dynamic_pressure)


def validate(result, data) -> dict[str, dict[str, float]]:
    """Fly the fitted model through the recorded elevator from trim; per-channel metrics."""
    m = model()
    ss = m.statespace(result.theta)
    # the model's inputs from the record: the elevator and the dynamic-pressure products
    u = data.with_model_inputs(ss.input_names).inputs
    sim = signals.simulate_flight(ss.A, ss.B, ss.C, ss.D, u, data.dt, hold="zoh-mid")
    out = {}
    for j, name in enumerate(data.output_names):
        y, yh = data.outputs[:, j], sim["y"][:, ss.output_names.index(name)]
        e = y - yh
        out[name] = {"rms": float(np.sqrt(np.mean(e**2))),
                     "fit %": float(100 * (1 - np.linalg.norm(e) / np.linalg.norm(y - y.mean()))),
                     "theil": float(np.linalg.norm(e) / (np.linalg.norm(y) + np.linalg.norm(yh)))}
    out["_simulation"] = sim["y"]
    return out


def run(data_dir: Path, out: Path | None = None, ekf: bool = True) -> dict:
    data = load(data_dir)
    print(f"HFB-320 record: {data.n_samples} samples, {1 / data.dt:g} Hz, channels "
          f"{data.output_names} + input {data.input_names}")
    results = {}
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always", aeframe.EstimationWarning)
        results["fd-mle"] = aeframe.get_estimator("fd-mle").fit(model(), data)
        if ekf:
            # (the filter with the dynamic pressure constant: docs/aircraft_file.md)
            results["ekf"] = aeframe.get_estimator(
                "ekf", biases=True, measurement_noise="estimate").fit(model("constant"), data)
    names = results["fd-mle"].parameter_names
    head = f"{'parameter':<10}" + "".join(f"{k:>22}" for k in results) + f"{'book (output error)':>24}"
    print("\n" + head + "\n" + "-" * len(head))
    for n in names:
        row = f"{n:<10}" + "".join(f"{r.estimates[n]:11.4f} ± {r.std[n]:8.4f}"
                                   for r in results.values())
        if n in BOOK:
            row += f"{BOOK[n][0]:13.3f} ± {BOOK[n][1]:7.3f}"
            if n == "Cm_q":
                row += "  (book: q c/2V0 at 104.67 m/s; x 105.98/104.67 = "\
                       f"{BOOK[n][0] * 105.98 / 104.67:.2f} at the trim speed)"
        print(row)
    fd = results["fd-mle"]
    cd0 = -model().system().structure.cx_trim          # drag at trim from the thrust balance
    print(f"(stability axes; drag-form equivalents: CL_alpha = -Cz_alpha - CD0 = "
          f"{-fd.estimates['Cz_alpha'] - cd0:.3f}, CD_alpha = CL0 - Cx_alpha, CD_V = -Cx_V, "
          f"CL_V = -Cz_V; CD0 = {cd0:.4f} from the thrust)")
    for w in rec:
        print(f"note: {str(w.message)[:160]}")
    metrics = validate(fd, data)
    print("\nfd-mle model flown through the recorded elevator (from trim):")
    print(f"{'channel':<8} {'rms':>10} {'fit %':>7} {'Theil U':>8}")
    for name in data.output_names:
        mt = metrics[name]
        print(f"{name:<8} {mt['rms']:10.4g} {mt['fit %']:7.1f} {mt['theil']:8.3f}")
    results["validation"] = metrics
    if out is not None:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        out.mkdir(parents=True, exist_ok=True)
        fig, axes = plt.subplots(len(data.output_names) + 1, 1, figsize=(8, 11), sharex=True)
        for ax, j in zip(axes, range(len(data.output_names)), strict=False):
            ax.plot(data.t, data.outputs[:, j], "k", lw=1, label="measured")
            ax.plot(data.t, metrics["_simulation"][:, j], "r--", lw=1, label="fd-mle model")
            ax.set_ylabel(f"{data.output_names[j]} [{data.output_units[j]}]")
        axes[0].legend(loc="upper right")
        axes[-1].plot(data.t, data.inputs[:, 0], "b", lw=1)
        axes[-1].set_ylabel("delta [rad]")
        axes[-1].set_xlabel("t [s]")
        fig.tight_layout()
        fig.savefig(out / "hfb320_longitudinal.png", dpi=110)
        print(f"wrote {out / 'hfb320_longitudinal.png'}")
    return results


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    p.add_argument("--data", type=Path, default=default_data_dir(),
                   help="folder holding hfb320_1_10.asc (default: the shared flight data)")
    p.add_argument("--out", type=Path, default=None, help="directory for the overlay plot")
    p.add_argument("--no-ekf", action="store_true", help="fd-mle only (faster)")
    args = p.parse_args(argv)
    if not (args.data / "hfb320_1_10.asc").is_file():
        print(f"no HFB-320 recording in {args.data}: nothing to do (give --data DIR)")
        return 0
    run(args.data, args.out, ekf=not args.no_ekf)
    return 0


if __name__ == "__main__":
    # exit only on failure: the documentation gallery runs this file in its own process
    if (status := main()) != 0:
        sys.exit(status)
