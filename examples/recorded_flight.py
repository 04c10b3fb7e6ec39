"""Short-period derivatives of the HFB-320 from its recorded 3-2-1-1 flight test.
==============================================================================

The recording ``hfb320_1_10.asc`` (R. V. Jategaonkar, *Flight Vehicle System Identification*,
supplementary data; 10 Hz, SI units, angles in radians; see ``../shared/data/flight/README.md``)
is read through a channel map into aeframe's channels, its trim (the mean of the first second)
removed, and the rigid short-period derivatives of ``examples/aircraft/hfb320.toml`` estimated by

* ``fd-mle`` on the record's Fourier transform (the Fourier bins of the record between 0.5 and
  8 rad/s: output error in the frequency domain, Cramér-Rao bounds), and
* ``ekf`` on the parameter-augmented state, with output biases, a little process noise on alpha
  and q (the constant-speed model leaves out the phugoid, speed and gravity terms the recording
  contains) and the measurement noise matched to the innovations.

Only the 3-2-1-1 part of the record (0-25 s) is used: the long elevator pulse that follows excites
the phugoid, which a constant-speed short-period model does not have. ``Cz_q`` and ``Cz_delta``
are held at zero, as in the book's model of this test case (lift without pitch-rate or elevator
terms; the recording cannot separate them). Column 11 of the file is the vertical acceleration
(about -1 g in level flight) and column 12 the lateral one: the README's warning that the source
list swaps their labels does not affect this channel map (checked in tests/test_flightfile.py).

Run::

    python examples/recorded_flight.py [--data DIR] [--out DIR]

It exits with a message (status 0) when the data folder is absent.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

import aeframe
from aeframe.core.errors import EstimationWarning

# the documentation gallery runs this file without __file__, from the examples folder
HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path.cwd()
DEFAULT_DATA = HERE.parents[1] / "shared" / "data" / "flight"
AIRCRAFT = HERE / "aircraft" / "hfb320.toml"

#: column map of hfb320_1_10.asc (1-based columns; units as recorded)
HFB320_CHANNELS = {
    "time": {"column": 1, "unit": "s"},
    "delta": {"column": 2, "unit": "rad"},       # elevator
    "alpha": {"column": 6, "unit": "rad"},
    "q": {"column": 8, "unit": "rad/s"},
    "a_z": {"column": 11, "unit": "m/s^2"},      # body z, positive down: about -g in level flight
}
FIXED = {"Cz_q": 0.0, "Cz_delta": 0.0}
BAND = (0.5, 8.0)          # rad/s: the short period, above the phugoid
WINDOW = (0.0, 25.0)       # s: the 3-2-1-1 maneuver and its response


def load(data_dir: Path) -> aeframe.TimeSeriesData:
    return aeframe.get_datasource("flight-file", path=data_dir / "hfb320_1_10.asc",
                                  channels=HFB320_CHANNELS, aircraft=AIRCRAFT, start=WINDOW[0],
                                  stop=WINDOW[1], trim="initial", trim_duration=1.0,
                                  band=BAND).load()


def model():
    return aeframe.get_model("rigid", AIRCRAFT, fixed=list(FIXED), values=FIXED)


def run(data_dir: Path, out: Path | None = None) -> dict:
    data = load(data_dir)
    print(f"HFB-320 record: {data.n_samples} samples at {1 / data.dt:g} Hz, t = "
          f"{data.t[0]:g}..{data.t[-1]:g} s; trim removed: "
          + ", ".join(f"{k} {v:+.4g}" for k, v in data.metadata["trim"].items()))
    results = {}
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always", EstimationWarning)
        fd = data.to_frequency_data()
        results["fd-mle"] = aeframe.get_estimator("fd-mle").fit(model(), fd)
        results["ekf"] = aeframe.get_estimator(
            "ekf", biases=True, measurement_noise="estimate",
            state_noise={"alpha": 1e-6, "q": 1e-5}).fit(model(), data)
    print(f"fd-mle: {fd.n_freq} Fourier bins in {BAND[0]:g}..{BAND[1]:g} rad/s; "
          f"ekf: mean NIS {results['ekf'].info['mean_nis']:.2f} (3 outputs), sensor noise matched "
          "to " + ", ".join(f"{o} {s:.3g}" for o, s in zip(data.output_names,
                                                           results["ekf"].info["measurement_noise_std"],
                                                           strict=True)))
    names = results["fd-mle"].parameter_names
    head = f"{'parameter':<10} {'fd-mle':>20} {'ekf':>20} {'difference / std':>17}"
    print("\nestimate ± std (Cz_q and Cz_delta held at 0)\n" + head + "\n" + "-" * len(head))
    for n in names:
        a, b = results["fd-mle"], results["ekf"]
        d = (a.estimates[n] - b.estimates[n]) / np.hypot(a.std[n], b.std[n])
        print(f"{n:<10} {a.estimates[n]:9.4f} ± {a.std[n]:7.4f} {b.estimates[n]:9.4f} ± "
              f"{b.std[n]:7.4f} {d:17.2f}")
    print("(Cz = -CL in stability axes; q made non-dimensional with c/2u, u = 104.67 m/s)")
    notes = [str(w.message) for w in rec]
    if notes:
        print(f"{len(notes)} estimation warning(s), e.g.: {notes[0][:200]}")
    if out is not None:
        import matplotlib
        matplotlib.use("Agg")
        from aeframe_plugins.kalman import plot_history
        out.mkdir(parents=True, exist_ok=True)
        fig, _ = plot_history(results["ekf"], true_values=results["fd-mle"].estimates,
                              reference_label="fd-mle estimate")
        fig.savefig(out / "hfb320_ekf_history.png", dpi=120)
        print(f"wrote {out / 'hfb320_ekf_history.png'} (dashed: the fd-mle estimates)")
    return results


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA,
                   help="folder holding hfb320_1_10.asc (default ../shared/data/flight)")
    p.add_argument("--out", type=Path, default=None, help="directory for the EKF history plot")
    args = p.parse_args(argv)
    if not (args.data / "hfb320_1_10.asc").is_file():
        print(f"no HFB-320 recording in {args.data}: nothing to do (give --data DIR)")
        return 0
    run(args.data, args.out)
    return 0


if __name__ == "__main__":
    # exit only on failure: the documentation gallery runs this file in its own process
    if (status := main()) != 0:
        sys.exit(status)
