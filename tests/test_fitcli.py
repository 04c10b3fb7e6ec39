"""``aeframe fit`` / ``aeframe validate`` and their library: fit metrics against hand computations,
the model-vs-record simulation against scipy, result.json round trips, named errors for bad
flags, and both shared recordings in ../shared/data/flight (skipped when absent)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import matplotlib
import numpy as np
import pytest
import scipy.signal

matplotlib.use("Agg")

import aeframe  # noqa: E402
from aeframe.cli import main as cli_main  # noqa: E402
from aeframe.cli.fit import toml_assignment  # noqa: E402
from aeframe.core.errors import DataError, InputError  # noqa: E402
from aeframe.inference import validation  # noqa: E402
from aeframe.studies import fitting  # noqa: E402
from conftest import FLIGHT  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
HFB = FLIGHT / "hfb320_1_10.asc"
ATTAS = FLIGHT / "fAttasElv1.mat"


# ---------------------------------------------------------------------------------------------
# metrics against hand computations
# ---------------------------------------------------------------------------------------------
def test_metrics_by_hand():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    yh = np.array([1.5, 2.0, 2.5, 4.0])
    # e = (-0.5, 0, 0.5, 0): sum e^2 = 0.5; y - mean = (-1.5, -0.5, 0.5, 1.5): sum^2 = 5
    # sum y^2 = 30, sum yh^2 = 2.25 + 4 + 6.25 + 16 = 28.5
    m = validation.fit_metrics(y, yh, ["x"])["x"]
    assert m["rms"] == pytest.approx(np.sqrt(0.5 / 4), rel=1e-15)
    assert m["fit_percent"] == pytest.approx(100 * (1 - np.sqrt(0.5 / 5)), rel=1e-14)
    assert m["theil"] == pytest.approx(np.sqrt(0.125) / (np.sqrt(7.5) + np.sqrt(7.125)), rel=1e-14)
    # perfect model, model = mean, zero model
    two = np.c_[y, y]
    mm = validation.fit_metrics(two, np.c_[y, np.full(4, 2.5)], ["a", "b"])
    assert (mm["a"]["rms"], mm["a"]["fit_percent"], mm["a"]["theil"]) == (0.0, 100.0, 0.0)
    assert mm["b"]["fit_percent"] == pytest.approx(0.0, abs=1e-12)
    assert validation.theil_inequality(y, np.zeros(4))[0] == pytest.approx(1.0)


def test_metrics_complex_by_hand():
    z = np.array([1 + 1j, 2 - 1j, -1 + 0j])
    h = np.array([1 + 0j, 2 - 1j, -1 + 1j])
    # e = (1j, 0, -1j): |e|^2 = (1, 0, 1); mean z = (2/3, 0); |z - mean|^2 = 1/9 + 1, 16/9 + 1, 25/9
    m = validation.fit_metrics(z, h)["0"]
    assert m["rms"] == pytest.approx(np.sqrt(2 / 3))
    assert m["fit_percent"] == pytest.approx(100 * (1 - np.sqrt(2) / np.sqrt(1 / 9 + 1 + 16 / 9 + 1
                                                                           + 25 / 9)))
    # |z|^2 = (2, 5, 1), |h|^2 = (1, 5, 2): both mean 8/3
    assert m["theil"] == pytest.approx(np.sqrt(2 / 3) / (2 * np.sqrt(8 / 3)))


def test_metric_input_errors():
    with pytest.raises(InputError, match="shape"):
        validation.fit_metrics(np.zeros((5, 2)), np.zeros((5, 3)))
    with pytest.raises(InputError, match="names"):
        validation.fit_metrics(np.zeros((5, 2)), np.zeros((5, 2)), ["a"])
    with pytest.raises(InputError, match="max_lag"):
        validation.residual_autocorrelation(np.zeros(10), max_lag=10)


def test_autocorrelation_against_direct_sum_and_white_band():
    rng = np.random.default_rng(3)
    e = np.c_[rng.standard_normal(500), np.cumsum(rng.standard_normal(500))]
    lags, acf, band = validation.residual_autocorrelation(e, max_lag=40)
    assert band == pytest.approx(1.96 / np.sqrt(500))
    for j in range(2):
        d = e[:, j] - e[:, j].mean()
        full = np.correlate(d, d, mode="full")[d.size - 1:]
        np.testing.assert_allclose(acf[:, j], full[:41] / full[0], rtol=1e-10, atol=1e-12)
    assert lags.tolist() == list(range(41))
    # a white sequence leaves about 5 % of its lags outside; a random walk nearly all
    assert np.mean(np.abs(acf[1:, 0]) > band) < 0.15
    assert np.mean(np.abs(acf[1:, 1]) > band) > 0.9


# ---------------------------------------------------------------------------------------------
# the model run on a record, against scipy
# ---------------------------------------------------------------------------------------------
@pytest.fixture
def rigid_tiny(tiny):
    return aeframe.get_model("rigid", tiny)


def test_simulate_record_matches_scipy_and_recovers_x0_and_biases(rigid_tiny):
    ss = rigid_tiny.statespace()
    dt, n = 0.02, 600
    t = np.arange(n) * dt
    u = 0.02 * np.sign(np.sin(1.1 * t)) * (t > 1.0)
    x0 = np.array([0.01, -0.02])
    bias = np.array([0.003, -0.001, 0.05])
    sysd = scipy.signal.cont2discrete((ss.A, ss.B, ss.C, ss.D), dt, method="zoh")
    _, y, _ = scipy.signal.dlsim(sysd[:4] + (dt,), u, t, x0=x0)
    data = aeframe.TimeSeriesData(t, u, y + bias, ["delta"], list(ss.output_names),
                                  metadata={"input_hold": "zoh"})
    chk = validation.simulate_record(rigid_tiny, data)
    np.testing.assert_allclose(chk.x0, x0, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(chk.bias, bias, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(chk.predicted, y + bias, rtol=1e-9, atol=1e-12)
    assert all(m["fit_percent"] == pytest.approx(100.0, abs=1e-6) for m in chk.metrics.values())
    # without the nuisance estimates: the zero-state response plus nothing, as scipy gives it
    _, y0, _ = scipy.signal.dlsim(sysd[:4] + (dt,), u, t)
    chk0 = validation.simulate_record(rigid_tiny, data, initial_state="zero", biases=False)
    np.testing.assert_allclose(chk0.predicted, y0, rtol=1e-9, atol=1e-13)
    # an input offset (trim not removed) is absorbed by a steady initial state plus biases
    data_off = aeframe.TimeSeriesData(t, u - 0.004, y, ["delta"], list(ss.output_names),
                                      metadata={"input_hold": "zoh"})
    chk_off = validation.simulate_record(rigid_tiny, data_off)
    np.testing.assert_allclose(chk_off.predicted, y, rtol=1e-8, atol=1e-11)


def test_simulate_record_names_missing_channels(rigid_tiny):
    t = np.arange(50) * 0.1
    data = aeframe.TimeSeriesData(t, np.zeros(50), np.zeros(50), ["aileron"], ["q"])
    with pytest.raises(DataError, match="aileron|delta"):
        validation.simulate_record(rigid_tiny, data)
    data = aeframe.TimeSeriesData(t, np.zeros(50), np.zeros(50), ["delta"], ["beta"])
    with pytest.raises(DataError, match="share none"):
        validation.simulate_record(rigid_tiny, data)
    with pytest.raises(InputError, match="initial_state"):
        validation.simulate_record(rigid_tiny, data, initial_state="trim")


# ---------------------------------------------------------------------------------------------
# fit -> result.json -> validate, on files the tests write
# ---------------------------------------------------------------------------------------------
NOISE = {"alpha": 2e-4, "q": 5e-4, "a_z": 2e-3}      # sensor noise std of the test recording


@pytest.fixture
def files(tmp_path, tiny, to_toml, tiny_spec):
    """A noisy simulated recording of the rigid tiny aircraft as CSV, its channel map and the
    aircraft TOML (starting derivatives 20 % off the truth)."""
    rec = aeframe.get_datasource(
        "simulated-time", aircraft=tiny, model="rigid", sample_rate=50.0,
        noise_std=NOISE, seed=4).load()
    csv = tmp_path / "rec.csv"
    cols = np.c_[rec.t, rec.inputs[:, 0], rec.outputs]
    header = "t,elev," + ",".join(rec.output_names)
    np.savetxt(csv, cols, delimiter=",", header=header, comments="")
    cmap = tmp_path / "channels.toml"
    cmap.write_text('[channels]\ntime = "t"\ndelta = "elev"\nalpha = "alpha"\nq = "q"\n'
                    'a_z = { column = "a_z", unit = "g" }\n')
    spec = dict(tiny_spec)
    spec.pop("modes")
    spec["derivatives"] = {k: 1.2 * v for k, v in spec["derivatives"].items()}
    ac = tmp_path / "ac.toml"
    ac.write_text(to_toml(spec))
    return {"csv": csv, "channels": cmap, "aircraft": ac, "truth": tiny.derivatives,
            "t_end": float(rec.t[-1])}


def _fit(files, out, *extra):
    return cli_main(["fit", str(files["csv"]), "--aircraft", str(files["aircraft"]),
                     "--channels", str(files["channels"]), "--out", str(out), *extra])


def test_fit_validate_round_trip(files, tmp_path):
    out = tmp_path / "fit"
    fitted = fitting.fit_file(files["csv"], files["aircraft"], channels=files["channels"],
                              window=(0, 20))
    fitting.write_fit(fitted, out, netcdf=False, plots=False)
    text = (out / "summary.txt").read_text()
    for key in ("Cz_alpha", "correlation", "fit metrics", "Theil U"):
        assert key in text
    rec = json.loads((out / "result.json").read_text())
    assert {"estimates", "std", "covariance", "settings", "data", "warnings", "model",
            "aircraft", "metrics"} <= set(rec)
    assert rec["data"]["sha256"] == hashlib.sha256(files["csv"].read_bytes()).hexdigest()
    assert rec["settings"]["estimator"] == fitting.RECORD_ESTIMATOR
    assert rec["model"]["free"] == list(aeframe.RIGID_DERIVATIVES)
    for name, truth in files["truth"].items():           # the fit worked: truth within 4 s.e.
        assert abs(rec["estimates"][name] - truth) < 4 * rec["std"][name] + 1e-9, name
    n = len(rec["parameters"])
    assert np.array(rec["covariance"]).shape == (n, n)
    # the embedded aircraft is the one fitted (not the file, which may change later)
    assert aeframe.parse_aircraft(rec["aircraft"]["toml"]).derivatives == \
        aeframe.load_aircraft(files["aircraft"]).derivatives
    # the rebuilt model is the fitted one, bit for bit
    rebuilt = fitting.rebuild_model(rec)
    for m in "ABCD":
        np.testing.assert_array_equal(getattr(rebuilt.statespace(), m),
                                      getattr(fitted.model.statespace(), m))
    # validate on the same data and window: exactly the fit's metrics, flagged as a re-check
    same = fitting.validate_file(out / "result.json", files["csv"], window=(0, 20))
    assert same.record["metrics"] == rec["metrics"]
    assert same.record["nuisance"] == rec["nuisance"]
    assert "re-checks the fit" in same.record["warnings"][0]
    # another window: another record; the model is right, so it still fits; not a re-check
    other = fitting.validate_file(out / "result.json", files["csv"],
                                  window=(20, files["t_end"]))
    assert not any("re-checks" in w for w in other.record["warnings"])
    # the model is right, so what is left is the sensor noise: RMS residual = its std, and
    # fit % = 100 (1 - sigma / std(y)) on both records
    for check in (same.check, other.check):
        for j, name in enumerate(check.output_names):
            sigma = NOISE[name]
            m = check.metrics[name]
            assert m["rms"] == pytest.approx(sigma, rel=0.1), name
            assert m["fit_percent"] == pytest.approx(
                100 * (1 - sigma / np.std(check.measured[:, j])), abs=1.5), name
    assert "validation metrics" in fitting.validation_report(other)


def test_trim_zero_round_trips(files, tmp_path, capsys):
    """``--trim-zero q``: the fit keeps q's trim-window mean, says so in result.json, and
    validate reads the other record the same way."""
    out = tmp_path / "fit"
    assert _fit(files, out, "--window", "0", "20", "--trim-zero", "q") == 0
    rec = json.loads((out / "result.json").read_text())
    assert rec["settings"]["trim_zero"] == ["q"]
    assert rec["data"]["trim_values"]["q"] == 0.0 and rec["data"]["trim_values"]["alpha"] != 0.0
    same = fitting.validate_file(out / "result.json", files["csv"], window=(0, 20))
    assert same.record["data"]["trim_zero"] == ["q"]
    assert same.record["data"]["trim_values"]["q"] == 0.0
    assert same.record["metrics"] == rec["metrics"]          # read as the fit read it
    # a validation record without the channel: named, pointing at the fit's result.json
    noq = tmp_path / "noq.toml"
    noq.write_text('[channels]\ntime = "t"\ndelta = "elev"\nalpha = "alpha"\n'
                   'a_z = { column = "a_z", unit = "g" }\n')
    with pytest.raises(DataError, match="trim_zero") as err:
        fitting.validate_file(out / "result.json", files["csv"], channels=noq)
    assert err.value.field == "settings.trim_zero" and "result.json" in str(err.value)
    assert "--trim-zero" in err.value.fix


@pytest.mark.slow
def test_fit_validate_cli_writes_everything(files, tmp_path, capsys):
    out, vout = tmp_path / "fit", tmp_path / "val"
    assert _fit(files, out, "--window", "0", "20") == 0
    text = capsys.readouterr().out
    assert "written:" in text and "fit metrics" in text
    for f in ("result.json", "result.nc", "summary.txt", "time_fit.png", "residuals.png"):
        assert (out / f).stat().st_size > 0, f
    # the frequency-domain cross-check on the same record also draws the Bode fit
    assert _fit(files, tmp_path / "fd", "--window", "0", "20", "--estimator", "fd-mle") == 0
    assert (tmp_path / "fd" / "bode_fit.png").stat().st_size > 0
    idata = aeframe.inference.load_netcdf(out / "result.nc")
    assert "posterior" in idata.groups()
    assert cli_main(["validate", str(out / "result.json"), str(files["csv"]), "--window", "20",
                     str(files["t_end"]), "--out", str(vout)]) == 0
    assert "validation metrics" in capsys.readouterr().out
    for f in ("validation.json", "validation.txt", "time_fit.png", "residuals.png"):
        assert (vout / f).stat().st_size > 0, f


def test_frequency_file_fit_and_round_trip(tmp_path, tiny, capsys):
    from aeframe_plugins.datasources import write_frequency_file
    data = aeframe.get_datasource("simulated-frequency", aircraft=tiny, model="rigid",
                                  noise_relative=0.02, seed=2, n_freq=60).load()
    f = write_frequency_file(data, tmp_path / "resp.csv")
    assert fitting.detect_source(f) == "frequency-file"
    assert cli_main(["fit", str(f), "--aircraft", "c2"]) == 0          # detected, printed
    assert "model vs measured frequency responses" in capsys.readouterr().out
    out = tmp_path / "fit"
    fitted = fitting.fit_file(f, tiny)
    fitting.write_fit(fitted, out, netcdf=False, plots=False)
    rec = json.loads((out / "result.json").read_text())
    assert rec["settings"]["source"] == "frequency-file"
    assert rec["settings"]["estimator"] == fitting.FREQUENCY_ESTIMATOR
    for name, truth in tiny.derivatives.items():
        assert abs(rec["estimates"][name] - truth) < 4 * rec["std"][name], name
    v = fitting.validate_file(out / "result.json", f)
    assert v.record["metrics"] == rec["metrics"]
    # a time window or a channel map make no sense for frequency responses
    assert cli_main(["fit", str(f), "--aircraft", "c2", "--window", "0", "1"]) == 1
    assert "time window applies to recordings" in capsys.readouterr().err
    assert cli_main(["fit", str(f), "--aircraft", "c2", "--trim-zero", "q"]) == 1
    assert "trim_zero applies to recordings" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# bad flags: named errors
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, key, value", [
    ("keep=[1,2]", "keep", [1, 2]), ('measured_inputs=["V","theta"]', "measured_inputs",
                                     ["V", "theta"]),
    ("values={Cz_q=0.0}", "values", {"Cz_q": 0.0}), ("tol=1e-8", "tol", 1e-8),
    ("rigid_body=longitudinal", "rigid_body", "longitudinal"), ("flag=true", "flag", True)])
def test_toml_assignment(text, key, value):
    assert toml_assignment(text) == (key, value)


def _one_error(err: str, *needles: str) -> None:
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], (n, lines[0])


@pytest.mark.parametrize("extra, code, needles", [
    (["-o", "keep"], 2, ["not KEY=VALUE"]),
    (["-o", "keep=[1,"], 2, ["not a TOML literal"]),
    (["-o", "x=1", "-o", "x=2"], 2, ["given twice"]),
    (["-s", "=3"], 2, ["not KEY=VALUE"]),
    (["--source", "wav"], 2, ["invalid choice"]),
    (["--window", "0"], 2, ["--window"]),
    (["--window", "30", "10"], 1, ["window", "T0 < T1"]),
    (["--estimator", "nope"], 1, ["nope"]),
    (["-o", "kep=[1]"], 1, ["kep", "valid options"]),
    (["-s", "max_iterations=3"], 1, ["max_iterations", "valid options"]),
    (["--band", "8", "0.5"], 1, ["band"]),
    (["--trim-zero", "r"], 1, ["trim_zero", "'r'"]),
    (["--trim-zero", "alpha"], 1, ["trim_zero", "not zero in steady flight"]),
])
def test_fit_bad_flags_are_named_errors(files, tmp_path, capsys, extra, code, needles):
    with pytest.raises(SystemExit) if code == 2 else _nullcontext() as exc:
        rc = _fit(files, tmp_path / "x", *extra)
    rc = exc.value.code if code == 2 else rc
    assert rc == code
    _one_error(capsys.readouterr().err, *needles)


class _nullcontext:
    def __enter__(self):
        return None

    def __exit__(self, *a):
        return False


def test_fit_and_validate_missing_things(files, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        cli_main(["fit", str(files["csv"])])             # no --aircraft
    assert exc.value.code == 2
    _one_error(capsys.readouterr().err, "--aircraft")
    assert cli_main(["fit", str(tmp_path / "none.csv"), "--aircraft", "c2"]) == 1
    _one_error(capsys.readouterr().err, "none.csv", "not found")
    bad = tmp_path / "bad.json"
    bad.write_text('{"estimates": {}}')
    assert cli_main(["validate", str(bad), str(files["csv"])]) == 1
    _one_error(capsys.readouterr().err, "bad.json", "not an aeframe fit result")
    assert cli_main(["validate", str(tmp_path / "no.json"), str(files["csv"])]) == 1
    _one_error(capsys.readouterr().err, "no.json", "not found")
    odd = tmp_path / "rec.xyz"
    odd.write_text("1 2\n")
    with pytest.raises(DataError, match="--source"):
        fitting.detect_source(odd)


# ---------------------------------------------------------------------------------------------
# the shared recordings
# ---------------------------------------------------------------------------------------------
HFB_ARGS = ["--aircraft", str(REPO / "examples/aircraft/hfb320.toml"),
            "--channels", str(REPO / "examples/channels/hfb320.toml"),
            "-o", 'fixed=["Cz_q","Cz_delta"]', "-o", "values={Cz_q=0.0, Cz_delta=0.0}",
            "--band", "0.5", "8", "--estimator", "fd-mle"]


@pytest.mark.slow
@pytest.mark.skipif(not HFB.is_file(), reason="flight data absent")
def test_hfb320_fit_0_30_validate_30_60(tmp_path, capsys):
    out, vout = tmp_path / "fit", tmp_path / "val"
    assert cli_main(["fit", str(HFB), *HFB_ARGS, "--window", "0", "30", "--out", str(out)]) == 0
    assert cli_main(["validate", str(out / "result.json"), str(HFB), "--window", "30", "60",
                     "--out", str(vout)]) == 0
    capsys.readouterr()
    rec = json.loads((out / "result.json").read_text())
    val = json.loads((vout / "validation.json").read_text())
    assert rec["data"]["sha256"] == val["data"]["sha256"] == \
        hashlib.sha256(HFB.read_bytes()).hexdigest()
    assert rec["data"]["n_samples"] == 300 and val["data"]["n_samples"] == 300
    # the short-period model follows the 3-2-1-1 (fit > 50 % on every channel) and its
    # moment derivatives are stable and well determined
    assert all(m["fit_percent"] > 50 for m in rec["metrics"].values())
    assert rec["estimates"]["Cm_alpha"] < 0 and rec["estimates"]["Cm_q"] < 0
    assert rec["std"]["Cm_alpha"] < 0.1 * abs(rec["estimates"]["Cm_alpha"])
    # validation on the pulse: alpha still follows; the coloured residuals are reported
    assert val["metrics"]["alpha"]["fit_percent"] > 50
    assert any("coloured" in w for w in val["warnings"])
    # round trip: validating on the fitted window reproduces the fit exactly
    v = fitting.validate_file(out / "result.json", HFB, window=(0, 30))
    assert v.record["metrics"] == rec["metrics"]


@pytest.mark.skipif(not HFB.is_file(), reason="flight data absent")
def test_hfb320_longitudinal_measured_dynamic_pressure_fit_and_validate(tmp_path, capsys):
    """The longitudinal model with the dynamic pressure measured, fitted by td-mle on 0-40 s and
    flown on the rest: the scheduled inputs come from the record in both commands, and the
    moment derivatives are the book's output-error values (tests/test_hfb320_longitudinal.py;
    Cm_q at aeframe's normalization) within the fit's colour-corrected std."""
    out, vout = tmp_path / "fit", tmp_path / "val"
    args = ["--aircraft", str(REPO / "examples/aircraft/hfb320.toml"),
            "--channels", str(REPO / "examples/aircraft/hfb320_channels.toml"),
            "-o", 'rigid_body="longitudinal"', "-o", 'dynamic_pressure="measured"',
            "-o", 'fixed=["Cz_q","Cz_delta"]', "-o", "values={Cz_q=0.0, Cz_delta=0.0}"]
    assert cli_main(["fit", str(HFB), *args, "--window", "0", "40", "--out", str(out)]) == 0
    assert cli_main(["validate", str(out / "result.json"), str(HFB), "--channels",
                     str(REPO / "examples/aircraft/hfb320_channels.toml"), "--window", "40",
                     "60", "--out", str(vout)]) == 0
    capsys.readouterr()
    rec = json.loads((out / "result.json").read_text())
    val = json.loads((vout / "validation.json").read_text())
    book = {"Cm_alpha": -1.002, "Cm_q": -27.06 * 105.98 / 104.67, "Cm_delta": -1.437}
    for n, v in book.items():
        assert abs(rec["estimates"][n] - v) < rec["std"][n], n
    assert set(val["metrics"]) >= {"alpha", "q", "a_z", "V", "theta", "a_x", "q_dot"}
    assert val["metrics"]["alpha"]["fit_percent"] > 25
    assert not any("airspeed changes" in w for w in rec["warnings"])
    # held constant, the fit says what the speed change does and names the option
    data, _ = fitting.load_data(HFB, None, aircraft=REPO / "examples/aircraft/hfb320.toml",
                                channels=REPO / "examples/aircraft/hfb320_channels.toml")
    const = aeframe.get_model("rigid", REPO / "examples/aircraft/hfb320.toml",
                              rigid_body="longitudinal")
    (note,) = fitting.speed_notes(const, data)
    raw = np.loadtxt(HFB)[:, 4]                          # the record's airspeed column
    first = raw[:10].mean()                              # the trim: mean of the first second
    assert f"airspeed changes by {100 * np.ptp(raw) / first:.1f} %" in note, note
    assert "dynamic_pressure" in note
    assert fitting.speed_notes(aeframe.get_model("rigid", REPO / "examples/aircraft/hfb320.toml",
                                                 dynamic_pressure="measured"), data) == []


@pytest.mark.slow
@pytest.mark.skipif(not ATTAS.is_file(), reason="flight data absent")
def test_attas_fit_and_validate(tmp_path, capsys):
    args = ["--aircraft", str(REPO / "examples/aircraft/attas.toml"),
            "--channels", str(REPO / "examples/channels/attas.toml")]
    out, vout = tmp_path / "fit", tmp_path / "val"
    assert cli_main(["fit", str(ATTAS), *args, "--window", "0", "10", "--out", str(out)]) == 0
    assert cli_main(["validate", str(out / "result.json"), str(ATTAS), "--window", "10", "25",
                     "--out", str(vout)]) == 0
    capsys.readouterr()
    rec = json.loads((out / "result.json").read_text())
    val = json.loads((vout / "validation.json").read_text())
    assert rec["data"]["sample_rate"] == pytest.approx(25.0)
    # the doublet record is fitted well and the model predicts the rest of the manoeuvre
    assert all(m["fit_percent"] > 80 for m in rec["metrics"].values())
    assert all(m["fit_percent"] > 70 for m in val["metrics"].values())
    assert all(m["theil"] < 0.15 for m in val["metrics"].values())
    v = fitting.validate_file(out / "result.json", ATTAS, window=(0, 10))
    assert v.record["metrics"] == rec["metrics"]


def test_frequency_check_carries_coherence_and_plots(tiny):
    from aeframe.inference import fitplots
    rec = aeframe.get_datasource("simulated-time", aircraft=tiny, model="rigid", sample_rate=50.0,
                                 noise_std=NOISE, seed=1).load()
    h1 = rec.frequency_response_estimate()
    model = aeframe.get_model("rigid", tiny)
    chk = validation.compare_frequency(model, h1)
    assert chk.basis == "responses"
    np.testing.assert_array_equal(chk.coherence, np.asarray(h1.metadata["coherence"]))
    np.testing.assert_allclose(chk.predicted, model.frequency_response(h1.omega)[:, :, 0])
    fig, ax = fitplots.plot_frequency_fit(chk)
    assert ax.shape == (3, 3)                                   # magnitude, phase, coherence
    # the record's Fourier transform: metrics on the output transforms Z = H U
    fd = rec.to_frequency_data()
    chk_fd = validation.compare_frequency(model, fd)
    U = fd.metadata["input_transform"][:, None]
    assert chk_fd.basis == "output transforms"
    assert chk_fd.metrics == validation.fit_metrics(chk_fd.measured * U, chk_fd.predicted * U,
                                                    chk_fd.output_names)
    assert fitplots.plot_frequency_fit(chk_fd)[1].shape == (2, 3)
    t_chk = validation.simulate_record(model, rec)
    assert fitplots.plot_time_fit(t_chk)[1].shape == (4,)      # input + three outputs
    assert fitplots.plot_residuals(t_chk)[1].shape == (3, 2)
    import matplotlib.pyplot as plt
    plt.close("all")
