"""Fault corpus of the newest user surfaces, run as a new user would: ``aeframe design`` (and
its ``[[design]]`` study sections), several control effectors (aircraft ``[controls]``, channel
maps, MIMO frequency files, ``fre``), nonlinear models written in a session (and
``nonlinear-flexible``'s options), orthogonal multisines.

Every case is a named error (``InputError`` and subclasses, with ``field`` and ``fix``; on the
command line one ``error:`` line, no traceback), or a specific warning with the result flagged,
or the right numbers checked against an independent computation. Cases that passed before this
corpus are part of it too; the ones fixed with it say so (``# fixed``). Cases whose fix belongs
in a module other work was changing at the time were fixed after it landed (``# fixed``).
"""

from __future__ import annotations

import dataclasses
import io
import math
import warnings
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

import aeframe
from aeframe.cli import main as cli_main
from aeframe.core.errors import (
    AircraftError,
    DataError,
    DataWarning,
    EstimationWarning,
    InputError,
    ModelError,
    ParameterError,
)
from aeframe.core.registry import REGISTRY
from aeframe.signals import orthogonal_multisines, write_input_file
from test_faults_cli import _one_error
from test_nonlinear import _Decay

FLEXWING = resources.files("aeframe").joinpath("data", "flexwing.toml").read_text("utf-8")
EFFECTORS = ["bf", "wf_in", "wf_out"]
FW_OUT = ["alpha", "q", "a_z", "a_z@tip_fwd", "a_z@tip_aft"]


def _cli(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        rc = cli_main(list(argv))
    except SystemExit as e:       # argparse's usage errors
        rc = int(e.code or 0)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _csv(path: Path, header: list[str], *cols: np.ndarray) -> Path:
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=",".join(header), comments="")
    return path


# =============================================================================================
# 1. aeframe design
# =============================================================================================
DESIGN_ERRORS = [
    # (label, arguments, needles of the one error line)
    ("amplitude 0", ["--amplitude", "0"], ["design.amplitude_deg", "positive"]),
    ("amplitude negative", ["--amplitude", "-1"], ["design.amplitude_deg"]),
    ("amplitude NaN", ["--amplitude", "nan"], ["design.amplitude_deg"]),
    ("amplitude a string", ["--amplitude", "abc"], ["--amplitude", "invalid float"]),
    ("band above Nyquist", ["--band", "0.5", "400"], ["design.band", "Nyquist"]),
    ("band reversed", ["--band", "5", "1"], ["design.band"]),
    ("band NaN", ["--band", "nan", "5"], ["design.band"]),
    ("duration too short for the band", ["--duration", "2", "--band", "0.5", "5"],
     ["design.duration", "12.57 s"]),
    ("duration 0", ["--duration", "0"], ["design.duration"]),
    ("duration NaN", ["--duration", "nan"], ["design.duration"]),
    ("duration too short for any band", ["--duration", "0.01"], ["design.duration", "no band"]),
    ("sample rate 0", ["--sample-rate", "0"], ["design.sample_rate"]),
    ("sample rate negative", ["--sample-rate", "-5"], ["design.sample_rate"]),
    ("unknown effector", ["--effectors", "flap"], ["design.effectors", "flap"]),
    ("unknown model", ["--models", "fulll"], ["design.models", "fulll"]),
    ("unknown estimator", ["--estimators", "td-mlee"], ["design.estimators", "td-mlee"]),
    # fixed: a channel the record lacks (a typo) left that channel at the typical noise
    ("noise of a channel the aircraft lacks", ["--noise", "a_zz=0.01"],
     ["design.noise_std.a_zz", "does not have"]),
    ("negative noise", ["--noise", "a_z=-0.01"], ["design.noise_std.a_z", "positive"]),
    ("zero noise", ["--noise", "a_z=0"], ["design.noise_std.a_z"]),
    ("NaN noise", ["--noise", "a_z=nan"], ["design.noise_std.a_z"]),
    ("noise without a value", ["--noise", "a_z"], ["--noise", "CHANNEL=STD"]),
    ("unknown input design", ["--input", "dubblet"], ["kind", "dubblet"]),
    ("input file missing", ["--input", "/nonexistent/in.csv"], ["--input", "not found"]),
    ("criterion on an unknown model", ["--criterion", "A", "--criterion-model", "fulll"],
     ["fulll"]),
    ("criterion on an unknown parameter", ["--criterion", "A", "--parameters", "Cm_zz"],
     ["design.parameters", "Cm_zz"]),
    ("unknown aircraft", ["--aircraft", "c9"], ["c9"]),
    # fixed: an amplitude beyond the effector's limits was predicted as if flown
    ("amplitude beyond the effector's limits", ["--aircraft", "flexwing", "--amplitude", "30"],
     ["design.amplitude_deg", "limits"]),
]


@pytest.mark.parametrize("label,args,needles", DESIGN_ERRORS, ids=[c[0] for c in DESIGN_ERRORS])
def test_design_bad_arguments(capsys, label, args, needles):
    argv = ["design", *(["--aircraft", "c2"] if "--aircraft" not in args else []), *args,
            *(["--models", "rigid"] if "--models" not in args else []),
            *(["--estimators", "td-mle"] if "--estimators" not in args else [])]
    rc, _, err = _cli(capsys, *argv)
    assert rc in (1, 2)
    _one_error(err, *needles)


@pytest.mark.parametrize("kind", ["file", "under a file"])
def test_design_out_that_is_no_folder(tmp_path, capsys, kind):
    f = tmp_path / "afile"
    f.write_text("x")
    out = f if kind == "file" else f / "sub"
    rc, _, err = _cli(capsys, "design", "--aircraft", "c2", "--models", "rigid",
                      "--estimators", "td-mle", "--out", str(out))
    assert rc == 1
    _one_error(err, "--out")


def _sine_file(path: Path, header: list[str], dt: float = 0.02, amps_deg=(1.0,), T: float = 20.0):
    t = np.arange(0.0, T, dt)
    cols = [np.radians(a) * np.sin((2.0 + 1.3 * j) * t + j) for j, a in enumerate(amps_deg)]
    return _csv(path, header, t, *cols), t, cols


def test_design_input_file_at_another_rate_is_refused(tmp_path, capsys):
    """fixed: the time column was ignored, so a 10-Hz file was flown five times faster."""
    p, _, _ = _sine_file(tmp_path / "in.csv", ["time", "delta"], dt=0.1)
    rc, _, err = _cli(capsys, "design", "--aircraft", "c2", "--input", str(p), "--models",
                      "rigid", "--estimators", "td-mle")
    assert rc == 1
    _one_error(err, "--input.time", "0.1 s", "--sample-rate 10")


@pytest.mark.parametrize("aircraft,header", [
    ("c2", ["time", "delta", "flap"]),            # a second column was silently dropped
    ("flexwing", ["time", "elevator"]),           # a name that is no effector
    ("flexwing", ["time", "bf", "wf_in", "spoiler"]),
])
def test_design_input_file_columns_must_be_effectors(tmp_path, capsys, aircraft, header):
    """fixed: columns were taken by position (the first only), whatever their names."""
    p, _, _ = _sine_file(tmp_path / "in.csv", header, amps_deg=[1.0] * (len(header) - 1))
    rc, _, err = _cli(capsys, "design", "--aircraft", aircraft, "--input", str(p), "--models",
                      "rigid", "--estimators", "td-mle")
    assert rc == 1
    bad = [h for h in header[1:] if h not in (EFFECTORS if aircraft == "flexwing" else ["delta"])]
    _one_error(err, f"--input.{bad[0]}", "not effectors")


def test_design_input_file_of_several_effectors_in_any_column_order(tmp_path, capsys):
    """fixed: a flexwing input file (one column per effector, as the docs say) was refused as
    "one input signal for 3 effectors". Columns in another order than the aircraft's: each
    effector gets its own column (the peaks printed are the file's, per effector)."""
    p, _, cols = _sine_file(tmp_path / "in.csv", ["time", "wf_out", "bf", "wf_in"],
                            amps_deg=(3.0, 1.0, 2.0))
    rc, out, err = _cli(capsys, "design", "--aircraft", "flexwing", "--input", str(p),
                        "--models", "rigid", "--estimators", "td-mle")
    assert rc == 0, err
    peaks = {n: np.degrees(np.abs(c).max()) for n, c in zip(["wf_out", "bf", "wf_in"], cols,
                                                            strict=True)}
    line = next(ln for ln in out.splitlines() if ln.startswith("Planned record"))
    for n in EFFECTORS:
        assert f"{n} {peaks[n]:.3g} /" in line, (n, line)


def test_design_input_file_beyond_the_limits(tmp_path, capsys):
    """fixed: a planned input beyond the aircraft file's limits (20 deg) was predicted."""
    p, _, _ = _sine_file(tmp_path / "in.csv", ["time", "bf", "wf_in", "wf_out"],
                         amps_deg=(25.0, 1.0, 1.0))
    rc, _, err = _cli(capsys, "design", "--aircraft", "flexwing", "--input", str(p),
                      "--models", "rigid", "--estimators", "td-mle")
    assert rc == 1
    _one_error(err, "design.input", "'bf'", "limits")


def test_design_input_file_in_degrees_is_warned(tmp_path):
    """Suspicious but legal (C2 states no limits): a 115-deg peak, a file written in deg."""
    from aeframe.cli.design import _read_input_csv
    t = np.arange(0.0, 10.0, 0.02)
    p = _csv(tmp_path / "in.csv", ["time", "delta"], t, 2.0 * np.sin(2 * t))
    with pytest.warns(DataWarning, match=r"peaks at 115 deg.*in rad"):
        u = _read_input_csv(p, ["delta"], 50.0)
    assert np.allclose(u, 2.0 * np.sin(2 * t))


def test_design_input_file_with_nan(tmp_path, capsys):
    t = np.arange(0.0, 10.0, 0.02)
    u = 0.02 * np.sin(2 * t)
    u[7] = np.nan
    p = _csv(tmp_path / "in.csv", ["time", "delta"], t, u)
    rc, _, err = _cli(capsys, "design", "--aircraft", "c2", "--input", str(p), "--models",
                      "rigid", "--estimators", "td-mle")
    assert rc == 1
    _one_error(err, "design.input", "NaN")


def test_design_with_the_same_signal_on_two_effectors_is_flagged(tmp_path, capsys):
    """fixed: the prediction printed std of 4e5 for inseparable effectors with no word (and a
    numpy "invalid value in sqrt" warning); now a DataWarning and a NOTE line in the table, and
    ``input_notes`` in design.json."""
    from aeframe.studies import design
    t = np.arange(0.0, 30.0, 0.02)
    s = np.radians(1.0) * np.sin(2 * t) + np.radians(0.5) * np.sin(5.1 * t)
    u = np.column_stack([s, s, np.radians(1.0) * np.sin(3.3 * t)])
    exp = design.Experiment("flexwing", input=u, duration=30.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pred = design.predict(exp, ["rigid"], estimators=["td-mle"])
    assert [w for w in caught if issubclass(w.category, DataWarning)
            and "cannot be separated" in str(w.message) and "bf, wf_in" in str(w.message)]
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)]
    assert "NOTE planned input: these effectors' derivatives cannot be separated" in pred.table()
    assert pred.to_dict()["input_notes"] == pred.input_notes and len(pred.input_notes) == 1


def test_design_experiment_amplitude_table_with_an_unknown_effector():
    from aeframe.studies import design
    with pytest.raises(InputError) as e:
        design.Experiment("flexwing", amplitude_deg={"bf": 2.0, "flap": 2.0})
    assert e.value.field == "design.amplitude_deg" and "flap" in str(e.value)


# -- [[design]] study sections ------------------------------------------------------------------
_STUDY = '[study]\nname = "x"\n\n[[design]]\naircraft = ["c2"]\n'
STUDY_ERRORS = [
    ("amplitude 0", "amplitude_deg = 0.0", "design[1].amplitude_deg"),
    ("amplitude a string", 'amplitude_deg = "big"', "design[1].amplitude_deg"),
    ("negative amplitude in a list", "amplitude_deg = [2.0, -1.0]", "design[1].amplitude_deg"),
    ("duration a string", 'duration = "long"', "design[1].duration"),
    ("sample rate 0", "sample_rate = 0.0", "design[1].sample_rate"),
    # fixed: a noise for a channel the aircraft lacks was ignored
    ("noise of a channel the aircraft lacks", "noise_std = { a_zz = 0.01 }",
     "design[1].noise_std"),
    ("negative noise", "noise_std = { a_z = -0.01 }", "design[1].noise_std.a_z"),
    ("noise a string", 'noise_std = { a_z = "x" }', "design[1].noise_std.a_z"),
    ("unknown effector", 'effectors = ["flap"]', "design[1].effectors"),
    ("unknown model", 'models = ["fulll"]', "design[1].models"),
    ("unknown estimator", 'estimators = ["x"]', "design[1].estimators"),
    ("unknown input kind", 'input = ["dubblet"]', "design[1].input"),
    ("record shorter than its 3211", 'input = ["3211"]\nduration = [1.0]', "design[1].duration"),
    ("misspelt key", "amplitude = 2.0", "design[1].amplitude"),
    ("negative target std", "target_std = { Cm_q = -1.0 }", "design[1].target_std.Cm_q"),
    # fixed: a target std of a parameter no model estimates was ignored (no record length)
    ("target std of an unknown parameter", "target_std = { Cm_zz = 0.1 }",
     "design[1].target_std.Cm_zz"),
    ("model options the model rejects",
     'models = ["truncated"]\nmodel_options = { truncated = { keep = [7] } }',
     "design[1].model_options.truncated"),
]


@pytest.mark.parametrize("label,line,field", STUDY_ERRORS, ids=[c[0] for c in STUDY_ERRORS])
def test_design_study_section_bad_values(tmp_path, capsys, label, line, field):
    extra = ("" if "models" in line else 'models = ["rigid"]\n') + \
            ("" if "estimators" in line else 'estimators = ["td-mle"]\n')
    spec = tmp_path / "study.toml"
    spec.write_text(_STUDY + extra + line + "\n")
    rc, _, err = _cli(capsys, "study", str(spec), "--check")
    assert rc == 1
    _one_error(err, str(spec), f"field '{field}'", "Fix:")


def test_design_study_section_good_values_pass_the_check(tmp_path, capsys):
    spec = tmp_path / "study.toml"
    spec.write_text(_STUDY + 'models = ["rigid"]\nestimators = ["td-mle"]\n'
                    "noise_std = { a_z = 0.005 }\ntarget_std = { Cm_q = 0.1 }\n")
    rc, out, err = _cli(capsys, "study", str(spec), "--check")
    assert rc == 0, err
    assert "1 predicted design" in out


# =============================================================================================
# 2. several control effectors
# =============================================================================================
CONTROLS_ERRORS = [
    ("mistyped Cm", ("Cm = -0.45\n", "Cmm = -0.45\n"), "controls.bf.Cmm"),
    ("Cm written with the effector's name", ("Cm = -0.45\n", "Cm_bf = -0.45\n"),
     "controls.bf.Cm_bf"),
    ("Cz a string", ("Cz = -0.25\n", 'Cz = "-0.25"\n'), "controls.bf.Cz"),
    ("Ceta with a NaN", ("Ceta = [0.05, 0.02]", "Ceta = [0.05, nan]"), "controls.bf.Ceta"),
    ("limits of 0", ('min = -20.0, max = 20.0, unit = "deg" }\nCz = -0.25',
                     'min = 0.0, max = 0.0, unit = "deg" }\nCz = -0.25'), "controls.bf.limits"),
    ("limit a string", ('min = -20.0, max = 20.0, unit = "deg" }\nCz = -0.25',
                        'min = "a", max = 20.0, unit = "deg" }\nCz = -0.25'),
     "controls.bf.limits.min.value"),
    ("effector derivative in [derivatives]", ("Cm_q = -10.0\n", "Cm_q = -10.0\nCz_bf = -0.3\n"),
     "derivatives.Cz_bf"),
    ("effector named q", ("[controls.bf]", "[controls.q]"), "controls.q"),
]


@pytest.mark.parametrize("label,edit,field", CONTROLS_ERRORS, ids=[c[0] for c in CONTROLS_ERRORS])
def test_controls_table_bad_entries(label, edit, field):
    assert edit[0] in FLEXWING
    with pytest.raises(AircraftError) as e:
        aeframe.aero.aircraft.parse_aircraft(FLEXWING.replace(edit[0], edit[1], 1), source="x.toml")
    assert e.value.field == field and e.value.fix and "x.toml" in str(e.value)


def test_effector_named_thrust_clashes_only_with_a_measured_thrust():
    """fixed: 'thrust' was accepted and nonlinear-flexible then had two inputs named thrust; an
    effector may carry the name for the linear models (and nonlinear-flexible with the file's
    constant thrust), the measured-thrust model refuses it by name."""
    ac = aeframe.aero.aircraft.parse_aircraft(FLEXWING.replace("[controls.bf]",
                                                               "[controls.thrust]"), source="x.toml")
    assert "thrust" in aeframe.get_model("full", ac).input_names
    assert aeframe.get_model("nonlinear-flexible", ac, thrust="constant").input_names.count(
        "thrust") == 1
    with pytest.raises(ParameterError) as e:
        aeframe.get_model("nonlinear-flexible", ac)
    assert e.value.field == "thrust" and "thrust='constant'" in e.value.fix


def test_controls_table_duplicate_effector():
    with pytest.raises(AircraftError, match=r"not valid TOML.*declare .*bf.* twice"):
        aeframe.aero.aircraft.parse_aircraft(FLEXWING.replace("[controls.wf_in]",
                                                              "[controls.bf]"), source="x.toml")


@pytest.fixture(scope="module")
def fw_record(tmp_path_factory):
    """A flexwing record (20 s at 50 Hz, a different two-tone signal on every effector, sensor
    noise) as CSV (inputs in deg)."""
    d = tmp_path_factory.mktemp("fw")
    t = np.arange(0.0, 20.0, 0.02)
    U = np.column_stack([np.radians(1.5) * (np.sin(w1 * t) + 0.5 * np.sin(w2 * t + 1))
                         for w1, w2 in ((1.1, 7.3), (2.3, 11.0), (3.7, 5.1))])
    noise = {"alpha": 2e-4, "q": 5e-4, "a_z": 2e-3, "a_z@tip_fwd": 5e-3, "a_z@tip_aft": 5e-3}
    data = aeframe.get_datasource("simulated-time", aircraft="flexwing", model="full", input=U,
                                  sample_rate=50.0, noise_std=noise, seed=3).load()
    cols = ["time", *EFFECTORS, *data.output_names]
    path = _csv(d / "rec.csv", cols, data.t, np.degrees(data.inputs), data.outputs)
    return {"dir": d, "csv": path, "data": data, "cols": cols}


def _fw_map(path: Path, effectors: dict[str, str]) -> Path:
    lines = ["[channels]", 'time = "time"']
    lines += [f'{e} = {{column = "{c}", unit = "deg"}}' for e, c in effectors.items()]
    lines += [f'"{o}" = "{o}"' for o in FW_OUT]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_channel_map_naming_an_effector_the_aircraft_lacks(fw_record, capsys, tmp_path):
    cmap = _fw_map(tmp_path / "map.toml", {"bf": "bf", "wf_in": "wf_in", "flap3": "wf_out"})
    rc, _, err = _cli(capsys, "fit", str(fw_record["csv"]), "--aircraft", "flexwing",
                      "--channels", str(cmap), "--estimator", "fd-mle")
    assert rc == 1
    _one_error(err, "flap3", "channels")


def test_channel_map_putting_one_column_on_two_effectors(fw_record, capsys, tmp_path):
    cmap = _fw_map(tmp_path / "map.toml", {"bf": "bf", "wf_in": "bf", "wf_out": "wf_out"})
    rc, _, err = _cli(capsys, "fit", str(fw_record["csv"]), "--aircraft", "flexwing",
                      "--channels", str(cmap), "--estimator", "fd-mle")
    assert rc == 1
    _one_error(err, "mapped to both")


def test_record_with_the_same_signal_on_two_effectors_is_flagged(fw_record, tmp_path):
    """Two columns of the file carry one signal: the fit's result names the pair."""
    from aeframe.studies.fitting import fit_file
    data = fw_record["data"]
    U = np.degrees(data.inputs)
    U[:, 1] = U[:, 0]
    path = _csv(tmp_path / "same.csv", fw_record["cols"], data.t, U, data.outputs)
    cmap = _fw_map(tmp_path / "map.toml", {e: e for e in EFFECTORS})
    fitted = fit_file(path, "flexwing", channels=cmap, model="full", estimator="fd-mle")
    assert any("cannot be separated" in w and "bf, wf_in" in w
               for w in fitted.result.warnings), fitted.result.warnings


# -- MIMO frequency files -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def mimo_file(tmp_path_factory):
    from aeframe_plugins.datasources import write_frequency_file
    d = aeframe.get_datasource("simulated-frequency", aircraft="flexwing", model="full",
                               n_freq=40, noise_std=0.01, seed=2).load()
    path = tmp_path_factory.mktemp("mimo") / "mimo.csv"
    write_frequency_file(d, path)
    lines = path.read_text().splitlines()
    return {"data": d, "path": path, "comment": lines[0], "header": lines[1].split(","),
            "rows": [ln.split(",") for ln in lines[2:]]}


def _edited(mf, tmp_path, *, drop=(), cells=None, header=None, short_row=None) -> Path:
    head = header or mf["header"]
    rows = [list(r) for r in mf["rows"]]
    for (col, i), v in (cells or {}).items():
        for r in (rows if i is None else [rows[i]]):
            r[head.index(col)] = v
    keep = [j for j, h in enumerate(head) if h not in drop]
    rows = [[r[j] for j in keep] for r in rows]
    if short_row is not None:
        rows[short_row] = rows[short_row][:-3]
    p = tmp_path / "edited.csv"
    p.write_text("\n".join([mf["comment"], ",".join(head[j] for j in keep)]
                           + [",".join(r) for r in rows]) + "\n")
    return p


MIMO_ERRORS = [
    ("missing imaginary part", {"drop": ["a_z/bf_im"]}, "a_z/bf_im"),
    ("missing output/input pair", {"drop": ["q/bf_re", "q/bf_im", "q/bf_std"]}, "q/bf_re"),
    ("NaN response", {"cells": {("q/wf_in_re", 5): "nan"}}, "response"),
    ("std all zero", {"cells": {("q/wf_in_std", None): "0"}}, "noise_std"),
    ("std zero at one point", {"cells": {("q/wf_in_std", 3): "0"}}, "noise_std"),
    ("std negative", {"cells": {("q/wf_in_std", 3): "-0.01"}}, "noise_std"),
    ("std NaN", {"cells": {("q/wf_in_std", 3): "nan"}}, "noise_std"),
    ("frequency NaN", {"cells": {("omega", 3): "nan"}}, "omega"),
    ("frequency repeated", {"cells": {("omega", 3): "0.3"}}, "omega"),
    ("row shorter than the header", {"short_row": 4}, "line 7"),
]


@pytest.mark.parametrize("label,edit,field", MIMO_ERRORS, ids=[c[0] for c in MIMO_ERRORS])
def test_mimo_frequency_file_faults(mimo_file, tmp_path, label, edit, field):
    if label == "frequency repeated":
        edit = {"cells": {("omega", 3): mimo_file["rows"][2][0]}}
    p = _edited(mimo_file, tmp_path, **edit)
    with pytest.raises(DataError) as e:
        aeframe.get_datasource("frequency-file", path=p).load()
    assert e.value.field == field and e.value.fix and str(p) in str(e.value)


def test_mimo_file_with_missing_std_columns_for_some_pairs(mimo_file, tmp_path):
    p = _edited(mimo_file, tmp_path, drop=["q/bf_std"])
    with pytest.raises(DataError, match=r"'_std' columns for 14 of 15"):
        aeframe.get_datasource("frequency-file", path=p).load()


def test_fre_on_a_frequency_file_without_std_is_named(mimo_file, tmp_path):
    p = _edited(mimo_file, tmp_path, drop=[h for h in mimo_file["header"] if h.endswith("_std")])
    data = aeframe.get_datasource("frequency-file", path=p).load()
    with pytest.raises(InputError, match="fd-mle"):
        aeframe.get_estimator("fre").fit(aeframe.get_model("full", "flexwing"), data)


@pytest.mark.parametrize("estimator", ["fd-mle", "fre"])
def test_frequency_file_with_inputs_in_another_order(mimo_file, tmp_path, estimator):
    """fixed (fd-mle): a file whose header lists the effectors in another order than the
    aircraft's was fitted as a one-input projection and failed at the end with "5 outputs x 1
    inputs". The estimates must equal those from the file in the aircraft's order."""
    from aeframe_plugins.datasources import write_frequency_file
    d = mimo_file["data"]
    perm = [2, 0, 1]
    swapped = dataclasses.replace(d, response=d.response[:, :, perm],
                                  noise_std=d.noise_std[:, :, perm],
                                  input_names=[d.input_names[j] for j in perm])
    in_order, loaded = (aeframe.get_datasource("frequency-file", path=write_frequency_file(
        x, tmp_path / f"{i}.csv")).load() for i, x in enumerate((d, swapped)))
    assert loaded.input_names == ["wf_out", "bf", "wf_in"]
    fits = []
    for data in (in_order, loaded):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", EstimationWarning)
            fits.append(aeframe.get_estimator(estimator).fit(
                aeframe.get_model("full", "flexwing"), data))
    ref, got = fits
    for n in ref.parameter_names:
        assert got.estimates[n] == pytest.approx(ref.estimates[n], rel=1e-6, abs=1e-9), n
        assert got.std[n] == pytest.approx(ref.std[n], rel=1e-5), n


def test_fre_on_a_record_without_noise_only_harmonics_says_so():   # fixed
    """Every bin of a one-period record carries one input's harmonic: the OMS noise estimate is
    impossible; fre silently used conditioned spectra instead (its result flagged only by the
    adequacy check). Expected: a warning naming the missing noise-only frequencies."""
    dt, T = 0.02, 10.0
    t = dt * np.arange(int(T / dt))
    U = np.zeros((t.size, 3))
    for j in range(3):
        for k in range(1 + j, t.size // 2, 3):
            U[:, j] += np.cos(2 * np.pi * k * t / T + np.pi * k * k / 83)
    U *= np.radians(1.0) / np.abs(U).max(axis=0)
    data = aeframe.get_datasource("simulated-time", aircraft="flexwing", model="full", input=U,
                                  sample_rate=50.0, noise_std=0.001, seed=1).load()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        aeframe.get_estimator("fre").fit(aeframe.get_model("full", "flexwing"), data)
    assert any("noise-only" in str(w.message) for w in caught)


# =============================================================================================
# 3. nonlinear models
# =============================================================================================
@pytest.fixture(scope="module")
def decay_record():
    """The small nonlinear model of tests/test_nonlinear.py simulated at a known truth."""
    from aeframe.signals.nonlinear import NonlinearSimulator
    t = np.arange(0, 20, 0.05)
    u = (np.where((t % 4) < 2, 1.0, -1.0) * (1 + 0.5 * np.sin(0.7 * t)))[:, None]
    y = NonlinearSimulator(_Decay(), u, 0.05).simulate(np.array([1.3, 1.7, 0.8]), np.array([0.2]))
    z = y + 0.02 * np.random.default_rng(7).standard_normal(y.shape)
    return aeframe.TimeSeriesData(t, u, z, ["delta"], ["x", "x2"],
                                  metadata={"source": "simulated (test)", "input_hold": "zoh"})


class _Abs(_Decay):            # |x| drops the imaginary part: complex-step derivative 0
    def f(self, x, u, p, t):
        return (-p["a"] * np.abs(x[:, 0]) - p["c"] * x[:, 0] ** 3 + p["b"] * u[:, 0])[:, None]


class _Real(_Decay):
    def f(self, x, u, p, t):
        return (-p["a"] * np.real(x[:, 0]) - p["c"] * x[:, 0] ** 3 + p["b"] * u[:, 0])[:, None]


class _AsFloat(_Decay):
    def f(self, x, u, p, t):
        xx = x.astype(float)
        return (-p["a"] * xx[:, 0] - p["c"] * xx[:, 0] ** 3 + p["b"] * u[:, 0])[:, None]


class _RealH(_Decay):
    def h(self, x, u, p, t):
        return np.array([np.real(x[:, 0]), x[:, 0] ** 2]).T


class _ListF(_Decay):          # f returns a list of rows of the right shape
    def f(self, x, u, p, t):
        return [[v] for v in (-p["a"] * x[:, 0] - p["c"] * x[:, 0] ** 3 + p["b"] * u[:, 0])]


class _ThreeOutputs(_Decay):
    def h(self, x, u, p, t):
        return np.array([x[:, 0], x[:, 0] ** 2, x[:, 0]]).T


class _NaNh(_Decay):
    def h(self, x, u, p, t):
        return np.array([x[:, 0], np.log(x[:, 0] - 10)]).T


class _UnknownParameter(_Decay):
    def f(self, x, u, p, t):
        return (-p["aa"] * x[:, 0])[:, None]


def _fit_registered(cls, data, estimator="td-mle", **settings):
    name = "faults-" + cls.__name__.strip("_").lower()
    aeframe.register("model", name)(type(cls.__name__.strip("_"), (cls,), {}))
    try:
        return aeframe.get_estimator(estimator, **settings).fit(aeframe.get_model(name), data)
    finally:
        REGISTRY.unregister("model", name)


@pytest.mark.parametrize("cls,fn", [(_Abs, "f"), (_Real, "f"), (_AsFloat, "f"), (_RealH, "h")])
@pytest.mark.parametrize("estimator", ["td-mle", "ekf"])
def test_model_that_drops_imaginary_parts_is_named(decay_record, cls, fn, estimator):
    """fixed: with complex_step = True (the default) such a model was fitted with wrong
    sensitivities: td-mle converged and reported std 30 % too small (0.0061 for a, against
    0.0089 from the correct model on the same record), without a word."""
    with pytest.raises(ModelError) as e:
        _fit_registered(cls, decay_record, estimator)
    assert e.value.field == "complex_step" and f"{fn}'s complex-step derivative" in str(e.value)
    assert "complex_step = False" in e.value.fix


def test_model_that_drops_imaginary_parts_fits_with_central_differences(decay_record):
    """The fix the error names: with complex_step = False, np.real(x) (x for a real state) gives
    the plain model's estimates and std (by complex step there)."""
    ref = _fit_registered(_Decay, decay_record)
    got = _fit_registered(type("RealCentral", (_Real,), {"complex_step": False}), decay_record)
    for n in ref.parameter_names:
        assert abs(got.estimates[n] - ref.estimates[n]) < 1e-3 * ref.std[n], n
        assert got.std[n] == pytest.approx(ref.std[n], rel=1e-3), n


def test_f_returning_a_list_of_rows_fits(decay_record):
    """fixed: a list of the right shape passed the shape check and then failed deep in the RK4
    stages ("can't multiply sequence by non-int of type 'float'"); now it is taken as an array
    and gives the array model's estimates."""
    ref = _fit_registered(_Decay, decay_record)
    got = _fit_registered(_ListF, decay_record)
    for n in ref.parameter_names:
        assert got.estimates[n] == pytest.approx(ref.estimates[n], rel=1e-9), n


@pytest.mark.parametrize("cls,field,needle", [
    (_ThreeOutputs, "h", ", 3) at t = 0 s; expected ("),
    (_NaNh, "h", "non-finite value for 'x2'"),
])
def test_h_faults_through_td_mle(decay_record, cls, field, needle):
    with pytest.raises(ModelError) as e:
        _fit_registered(cls, decay_record)
    assert e.value.field == field and needle in str(e.value) and e.value.fix


def test_f_reading_an_unknown_parameter(decay_record):
    with pytest.raises(ParameterError) as e:
        _fit_registered(_UnknownParameter, decay_record)
    assert e.value.field == "aa" and "a, b, c" in e.value.fix


@pytest.mark.parametrize("estimator", ["td-mle", "eq-error"])
def test_a_model_with_nothing_free(estimator):
    """fixed: td-mle and eq-error failed in numpy ("cannot reshape array of size 0")."""
    data = aeframe.get_datasource("simulated-time", aircraft="c2", model="rigid",
                                  sample_rate=50.0, noise_std={"alpha": 1e-3, "q": 1e-3,
                                                               "a_z": 5e-3}, seed=1).load()
    with pytest.raises(ParameterError) as e:
        aeframe.get_estimator(estimator).fit(aeframe.get_model("rigid", "c2", free=[]), data)
    assert e.value.field == "free" and "nothing to estimate" in str(e.value)


NONLINEAR_FLEXIBLE_OPTIONS = [
    ({"modes": [5]}, "modes"), ({"modes": [0]}, "modes"), ({"modes": [1, 1]}, "modes"),
    ({"modes": "1"}, "modes"), ({"modes": [1.5]}, "modes"), ({"modes": True}, "modes"),
    ({"modes": [1, 2, 3, 4], "residualized": [1]}, "residualized"),
    ({"residualized": [9]}, "residualized"), ({"residualized": [1, 1]}, "residualized"),
    ({"residualized": "x"}, "residualized"), ({"residualized": True}, "residualized"),
    ({"thrust": "const"}, "thrust"), ({"thrust": 5.0}, "thrust"),
]


@pytest.mark.parametrize("opts,field", NONLINEAR_FLEXIBLE_OPTIONS,
                         ids=[str(o) for o, _ in NONLINEAR_FLEXIBLE_OPTIONS])
def test_nonlinear_flexible_bad_options(opts, field):
    with pytest.raises(InputError) as e:
        aeframe.get_model("nonlinear-flexible", "c2", **opts)
    assert e.value.field == field and e.value.fix


@pytest.mark.parametrize("opts,states", [
    ({"modes": [2], "residualized": [1]}, ["V", "alpha", "theta", "q", "eta_2", "etadot_2"]),
    ({"modes": [], "residualized": []}, ["V", "alpha", "theta", "q"]),
])
def test_nonlinear_flexible_legal_option_combinations(opts, states):
    assert aeframe.get_model("nonlinear-flexible", "c2", **opts).state_names == states


@pytest.fixture(scope="module")
def c2_record(tmp_path_factory):
    d = tmp_path_factory.mktemp("c2")
    data = aeframe.get_datasource("simulated-time", aircraft="c2", model="full", sample_rate=50.0,
                                  noise_std={"alpha": 1e-3, "q": 1e-3, "a_z": 5e-3},
                                  seed=1).load()
    csv = _csv(d / "rec.csv", ["t", "elev", *data.output_names], data.t, data.inputs[:, 0],
               data.outputs)
    cmap = d / "map.toml"
    cmap.write_text('[channels]\ntime = "t"\ndelta = "elev"\nalpha = "alpha"\nq = "q"\n'
                    'a_z = { column = "a_z", unit = "g" }\n')
    return csv, cmap


NONLINEAR_CLI = [
    ("record without the thrust the model declares", ["--model", "nonlinear-longitudinal"],
     ["input_names", "thrust"]),
    ("nonlinear-flexible without thrust", ["--model", "nonlinear-flexible"],
     ["input_names", "thrust"]),
    ("modes a string", ["--model", "nonlinear-flexible", "-o", "modes=x", "-o",
                        "thrust=constant"], ["'modes'"]),
    ("reference speed a string", ["--model", "nonlinear-longitudinal", "-o",
                                  "reference_speed=fast"], ["'reference_speed'"]),
    ("reference speed negative", ["--model", "nonlinear-longitudinal", "-o",
                                  "reference_speed=-1"], ["'reference_speed'"]),
    ("reference speed NaN", ["--model", "nonlinear-longitudinal", "-o", "reference_speed=nan"],
     ["'reference_speed'"]),
    ("option of another model", ["--model", "nonlinear-longitudinal", "-o", "modes=[1]"],
     ["unexpected keyword argument 'modes'"]),
    ("free an unknown parameter", ["--model", "nonlinear-flexible", "-o", "thrust=constant",
                                   "-o", "free=['CL_zz']"], ["'CL_zz'", "unknown parameter"]),
    ("bounds reversed", ["--model", "nonlinear-flexible", "-o", "thrust=constant", "-o",
                         "bounds={CL_alpha=[5,1]}"], ["bounds.CL_alpha"]),
    ("value a string", ["--model", "nonlinear-flexible", "-o", "thrust=constant", "-o",
                        "values={CL_alpha='x'}"], ["'CL_alpha'", "not a number"]),
    ("thrust option a number", ["--model", "nonlinear-flexible", "-o", "thrust=1"],
     ["'thrust'"]),
]


@pytest.mark.parametrize("label,args,needles", NONLINEAR_CLI, ids=[c[0] for c in NONLINEAR_CLI])
def test_nonlinear_models_on_the_command_line(c2_record, capsys, label, args, needles):
    csv, cmap = c2_record
    rc, _, err = _cli(capsys, "fit", str(csv), "--aircraft", "c2", "--channels", str(cmap), *args)
    assert rc == 1
    _one_error(err, *needles)


# =============================================================================================
# 4. orthogonal multisines
# =============================================================================================
_N3 = ["a", "b", "c"]
_BAND = {"inputs": _N3, "duration": 20, "dt": 0.02, "omega_min": 0.5, "omega_max": 10}
OMS_ERRORS = [
    ("overlapping user harmonics", {"inputs": _N3, "duration": 20, "dt": 0.02,
                                    "harmonics": [[2, 5], [5, 8], [11]]}, "harmonics"),
    ("fewer harmonics than inputs", {**_BAND, "duration": 10, "omega_min": 1.0,
                                     "omega_max": 1.3}, "duration"),
    ("period shorter than the band's lowest frequency", {**_BAND, "duration": 2,
                                                         "omega_min": 0.3}, "duration"),
    ("amplitude table with an unknown name", {**_BAND, "amplitude_deg": {"a": 1, "b": 1,
                                                                         "zz": 1}},
     "amplitude_deg"),
    ("amplitude table leaving one out", {**_BAND, "amplitude_deg": {"a": 1, "b": 1}},
     "amplitude_deg"),
    ("negative amplitude", {**_BAND, "amplitude_deg": [1, -1, 1]}, "amplitude_deg"),
    ("NaN amplitude", {**_BAND, "amplitude_deg": [1, math.nan, 1]}, "amplitude_deg"),
    ("amplitudes for two of three", {**_BAND, "amplitude_deg": [1, 2]}, "amplitude_deg"),
    ("band above Nyquist", {**_BAND, "omega_max": 200}, "omega_max"),
    ("band reversed", {**_BAND, "omega_min": 5, "omega_max": 1}, "omega_min"),
    ("band NaN", {**_BAND, "omega_min": math.nan}, "omega_min"),
    ("harmonic above Nyquist", {"inputs": _N3, "duration": 20, "dt": 0.02,
                                "harmonics": [[2], [3], [600]]}, "harmonics[2]"),
    ("harmonic zero", {"inputs": _N3, "duration": 20, "dt": 0.02,
                       "harmonics": [[0], [3], [6]]}, "harmonics[0]"),
    ("harmonic not whole", {"inputs": _N3, "duration": 20, "dt": 0.02,
                            "harmonics": [[2.5], [3], [6]]}, "harmonics[0]"),
    ("no harmonics for one input", {"inputs": _N3, "duration": 20, "dt": 0.02,
                                    "harmonics": [[], [3], [6]]}, "harmonics[0]"),
    ("zero periods", {**_BAND, "periods": 0}, "periods"),
    ("negative sample interval", {**_BAND, "dt": -0.02}, "dt"),
    ("NaN duration", {**_BAND, "duration": math.nan}, "duration"),
    ("repeated input names", {**_BAND, "inputs": ["a", "a"]}, "inputs"),
    ("noise_every 1", {**_BAND, "noise_every": 1}, "noise_every"),
    ("negative power", {**_BAND, "power": [-1, 1, 1]}, "power[0]"),
    ("no inputs", {**_BAND, "inputs": 0}, "inputs"),
    ("period shorter than a sample", {**_BAND, "duration": 0.01}, "duration"),
]


@pytest.mark.parametrize("label,kw,field", OMS_ERRORS, ids=[c[0] for c in OMS_ERRORS])
def test_orthogonal_multisines_bad_arguments(label, kw, field):
    with pytest.raises(InputError) as e:
        orthogonal_multisines(**kw, restarts=0)
    assert e.value.field == field and e.value.fix


@pytest.mark.parametrize("label,kw,field", [
    ("fractional periods", {**_BAND, "periods": 1.5}, "periods"),            # fixed
    ("duration a string", {**_BAND, "duration": "20"}, "duration"),          # fixed
    ("negative restarts", {**_BAND, "restarts": -1}, "restarts"),            # fixed
], ids=["fractional periods", "duration a string", "negative restarts"])
def test_orthogonal_multisines_bad_arguments_named(label, kw, field):
    kw = {"restarts": 0, **kw}
    with pytest.raises(InputError) as e:
        orthogonal_multisines(**kw)
    assert e.value.field == field


@pytest.fixture(scope="module")
def oms_design():
    return orthogonal_multisines(["a", "b"], 20, 0.02, 0.5, 10, restarts=0)


@pytest.mark.parametrize("where", ["a folder", "under a file"])
def test_write_input_file_to_an_impossible_path(oms_design, tmp_path, where):
    """fixed: a raw IsADirectoryError / FileExistsError naming a temporary file."""
    (tmp_path / "afile").write_text("x")
    path = tmp_path if where == "a folder" else tmp_path / "afile" / "oms.csv"
    with pytest.raises(InputError) as e:
        write_input_file(oms_design, path)
    assert e.value.field == "path" and str(path) in str(e.value) and e.value.fix


def test_write_input_file_of_samples_instead_of_a_design(tmp_path):   # fixed
    with pytest.raises(InputError, match="MultisineDesign"):
        write_input_file(np.zeros((10, 2)), tmp_path / "x.csv")


def test_write_input_file_round_trip(oms_design, tmp_path):
    """The file the flight computer gets holds the design's samples (rad) under its names."""
    p = write_input_file(oms_design, tmp_path / "oms.csv")
    raw = np.genfromtxt(io.StringIO(p.read_text()), delimiter=",", names=True)
    assert list(raw.dtype.names) == ["time", "a", "b"]
    assert np.array_equal(raw["a"], np.asarray(oms_design.u)[:, 0])
    assert np.allclose(np.diff(raw["time"]), 0.02)


def test_orthogonal_multisines_take_numpy_scalars_and_whole_floats():
    """The argument checks refuse strings, bools and fractions, not numbers in another type:
    a 0-d array duration, a numpy dt, whole-valued floats for the counts."""
    a = orthogonal_multisines(["a", "b"], np.array(20.0), np.float64(0.02), 0.5, 10,
                              restarts=1.0, periods=2.0)
    b = orthogonal_multisines(["a", "b"], 20, 0.02, 0.5, 10, restarts=1, periods=2)
    assert a.periods == 2 and np.array_equal(a.u, b.u)
