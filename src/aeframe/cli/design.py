"""``aeframe design``: before the flight, the predicted uncertainty and bias of every estimation
model on a planned manoeuvre; optionally a multisine optimized for them."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..core.errors import InputError


def _noise(items: list[str] | None) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        try:
            if not sep or not key:
                raise ValueError
            out[key.strip()] = float(value)
        except ValueError:
            raise InputError(f"--noise {item!r} is not CHANNEL=STD", field="--noise",
                             fix="e.g. --noise alpha=0.001 --noise a_z=0.005 (channel units)") from None
    return out


def add_arguments_design(p: argparse.ArgumentParser) -> None:
    p.add_argument("--aircraft", required=True, help="built-in aircraft (c2, c3) or an aircraft TOML")
    p.add_argument("--models", nargs="+", default=None,
                   help="estimation models (default: full, truncated, residualized, rigid)")
    p.add_argument("--estimators", nargs="+", default=["td-mle", "fd-mle"],
                   help="estimators whose reports are predicted (default: td-mle fd-mle)")
    p.add_argument("--effectors", nargs="+", default=None,
                   help="effectors to excite (default: every effector of the aircraft)")
    p.add_argument("--duration", type=float, default=30.0, help="record length [s]")
    p.add_argument("--sample-rate", type=float, default=50.0, help="samples per second [Hz]")
    p.add_argument("--amplitude", type=float, default=2.0, help="peak deflection [deg]")
    p.add_argument("--band", type=float, nargs=2, metavar=("LO", "HI"), default=None,
                   help="multisine band [rad/s] (default: 0.3 rad/s or the 2nd harmonic to 1.3 x "
                        "the highest mode frequency)")
    p.add_argument("--input", default=None,
                   help="input design instead of the multisine: doublet, 3211, sweep, multisine "
                        "(aeframe.signals.design_input), or a CSV file (time, effector columns, rad)")
    p.add_argument("--noise", action="append", metavar="CHANNEL=STD",
                   help="sensor noise std per channel in channel units (rad, rad/s, g); "
                        "repeatable (default: aeframe.studies.design.TYPICAL_NOISE_STD)")
    p.add_argument("--criterion", choices=["none", "A", "D"], default="none",
                   help="optimize the multisine's harmonic powers for an A- or D-optimal estimate")
    p.add_argument("--limit", choices=["rms", "peak"], default="rms",
                   help="the optimized input keeps the reference's rms per effector (default) or "
                        "each effector's peak limit --amplitude (several effectors)")
    p.add_argument("--criterion-model", default="full", help="model the criterion is taken on")
    p.add_argument("--parameters", nargs="+", default=None,
                   help="parameters of the criterion (default: the model's free parameters)")
    p.add_argument("--out", default=None,
                   help="directory for design.json, input.csv, design.txt and plots (default: print only)")


def _read_input_csv(path: Path, controls: list[str], sample_rate: float) -> object:
    """The input file's samples, rad: ``(N,)`` for one effector, ``(N, m)`` in the aircraft's
    control order for several (effectors the file leaves out stay at trim). Its columns must be
    the aircraft's effectors (one unnamed column is fine on a one-effector aircraft) and its time
    step the planned ``--sample-rate``: the samples are played one per ``1/sample_rate``, so a
    file at another rate would be flown faster or slower than written."""
    import warnings

    import numpy as np

    from ..core.errors import DataError, DataWarning
    try:
        raw = np.genfromtxt(path, delimiter=",", names=True)
    except (OSError, ValueError) as exc:
        raise DataError(f"cannot read the input file: {exc}", source=str(path), field="--input",
                        fix="a CSV with a header: time, one column per effector (rad)") from None
    names = list(raw.dtype.names or [])
    if len(names) < 2 or names[0] != "time":
        raise DataError("the input file's first column must be 'time', then one per effector",
                        source=str(path), field="--input", fix="write it with aeframe design")
    cols = names[1:]
    unknown = [c for c in cols if c not in controls]
    if unknown and not (len(controls) == 1 and len(cols) == 1):
        raise DataError(f"column(s) {unknown} are not effectors of the aircraft",
                        source=str(path), field=f"--input.{unknown[0]}",
                        fix=f"name the columns after the effectors {controls}")
    t = np.atleast_1d(np.asarray(raw["time"], dtype=float))
    step = np.diff(t)
    dt = 1.0 / float(sample_rate) if float(sample_rate) > 0 else float("nan")
    rate_ok = np.isfinite(float(sample_rate)) and float(sample_rate) > 0   # else Experiment says
    if rate_ok and t.size >= 2 and not (np.all(np.isfinite(step))
                            and np.allclose(step, dt, rtol=1e-6, atol=1e-9)):
        have = float(np.median(step)) if np.all(np.isfinite(step)) else float("nan")
        raise DataError(f"time step {have:.6g} s (or not uniform); the plan samples every "
                        f"{dt:.6g} s (--sample-rate {float(sample_rate):g})", source=str(path),
                        field="--input.time",
                        fix=f"resample the file to {float(sample_rate):g} Hz, or plan at its rate: "
                            f"--sample-rate {1.0 / have:.6g}" if have > 0 else
                            "give uniformly increasing times")
    if len(controls) == 1:
        u = np.atleast_1d(np.asarray(raw[cols[0]], dtype=float))
    else:
        u = np.zeros((t.size, len(controls)))
        for c in cols:
            u[:, controls.index(c)] = np.atleast_1d(np.asarray(raw[c], dtype=float))
    peak = float(np.nanmax(np.abs(u))) if u.size else 0.0
    if peak > np.deg2rad(30.0):
        warnings.warn(f"{path}: the input peaks at {np.rad2deg(peak):.3g} deg ({peak:.3g} rad): "
                      "input files are in rad; is it written in degrees?", DataWarning,
                      stacklevel=2)
    return u


def run_design(args: argparse.Namespace) -> int:
    from ..core.io import ensure_output_dir
    from ..studies import design
    if args.out:
        ensure_output_dir(args.out)
    from ..aero.aircraft import load_aircraft
    spec: object = None
    aircraft = load_aircraft(args.aircraft)
    if args.input is not None:
        p = Path(args.input)
        controls = [c.name for c in getattr(aircraft, "controls", [])] or ["delta"]
        spec = (_read_input_csv(p, controls, args.sample_rate) if p.suffix.lower() == ".csv"
                else args.input)
    exp = design.Experiment(aircraft, input=spec, duration=args.duration,
                            sample_rate=args.sample_rate, noise_std=_noise(args.noise),
                            amplitude_deg=args.amplitude, effectors=args.effectors,
                            band=tuple(args.band) if args.band else None)
    u = None
    if args.criterion != "none":
        opt = design.optimize_multisine(exp, args.criterion_model, criterion=args.criterion,
                                        parameters=args.parameters, limit=args.limit)
        u = opt.input
        print(f"{args.criterion}-optimal multisine on {args.criterion_model} "
              f"({', '.join(opt.parameters)}): {int((opt.weights > 1e-4 * opt.weights.max()).sum())} "
              f"of {opt.omega.size} harmonics carry power; predicted criterion "
              f"{opt.predicted:.4g} vs {opt.predicted_reference:.4g} for the Schroeder multisine "
              f"{'of the same rms' if args.limit == 'rms' else 'at the same peaks'} "
              f"({100 * opt.reduction:.0f} % lower)")
    pred = design.predict(exp, args.models, estimators=args.estimators, input_samples=u,
                          progress=lambda s: print(f"predicting {s}", flush=True))
    print(pred.table())
    if args.out:
        files = design.write_design(pred, args.out)
        print("\nwritten: " + ", ".join(str(f) for f in files.values()))
    return 0
