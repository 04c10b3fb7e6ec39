"""flight-file: round trips through files the tests write (CSV, text, NPZ, MATLAB .mat with named
variables and a SIDPAC-style fdata matrix), every bad-file error, and the two real recordings in
../shared/data/flight (skipped when absent)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io

import aeframe
from aeframe.core.errors import DataError, InputError
from aeframe.core.units import G0
from conftest import FLIGHT, load_example

N, FS = 400, 50.0


@pytest.fixture
def signals_si():
    """Reference channels in aeframe units (rad, rad/s, g) and their recorded forms."""
    rng = np.random.default_rng(0)
    t = np.arange(N) / FS
    delta = 0.02 * np.sign(np.sin(1.3 * t))
    alpha = 0.05 + 0.01 * np.sin(2.0 * t) + 1e-4 * rng.standard_normal(N)
    q = 0.02 * np.cos(2.0 * t)
    a_z = -1.0 + 0.1 * np.sin(2.0 * t + 0.3)
    return {"time": t, "delta": delta, "alpha": alpha, "q": q, "a_z": a_z}


RECORDED_UNITS = {"time": ("s", 1.0), "delta": ("deg", np.pi / 180), "alpha": ("deg", np.pi / 180),
                  "q": ("deg/s", np.pi / 180), "a_z": ("m/s^2", 1 / G0)}


def recorded(sig):
    """The channels as a recorder would store them (degrees, m/s^2)."""
    return {k: v / RECORDED_UNITS[k][1] for k, v in sig.items()}


def named_map():
    return {k: {"column": f"{k}_rec", "unit": RECORDED_UNITS[k][0]} for k in RECORDED_UNITS}


def check(data, sig):
    assert data.output_names == ["alpha", "q", "a_z"] and data.input_names == ["delta"]
    np.testing.assert_allclose(data.t, sig["time"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(data.inputs[:, 0], sig["delta"], rtol=1e-10, atol=1e-15)
    for j, c in enumerate(("alpha", "q", "a_z")):
        np.testing.assert_allclose(data.outputs[:, j], sig[c], rtol=1e-10, atol=1e-14)


def write_csv(path, cols: dict, header=True, sep=","):
    names = list(cols)
    M = np.column_stack([cols[n] for n in names])
    lines = ["# recorded by a test"] + ([sep.join(names)] if header else [])
    lines += [sep.join(repr(float(v)) for v in row) for row in M]
    path.write_text("\n".join(lines) + "\n")


def test_csv_round_trip(tmp_path, signals_si):
    rec = {f"{k}_rec": v for k, v in recorded(signals_si).items()}
    write_csv(tmp_path / "f.csv", rec)
    data = aeframe.get_datasource("flight-file", path=tmp_path / "f.csv", channels=named_map(),
                                  trim=None).load()
    check(data, signals_si)
    assert data.metadata["input_hold"] == "none"


def test_whitespace_text_by_column_number(tmp_path, signals_si):
    rec = recorded(signals_si)
    order = ["time", "q", "delta", "a_z", "alpha"]
    write_csv(tmp_path / "f.asc", {k: rec[k] for k in order}, header=False, sep="   ")
    cmap = {k: {"column": order.index(k) + 1, "unit": RECORDED_UNITS[k][0]} for k in order}
    data = aeframe.get_datasource("flight-file", path=tmp_path / "f.asc", channels=cmap,
                                  trim=None).load()
    check(data, signals_si)


def test_npz_named_and_matrix(tmp_path, signals_si):
    rec = recorded(signals_si)
    np.savez(tmp_path / "named.npz", **{f"{k}_rec": v for k, v in rec.items()})
    data = aeframe.get_datasource("flight-file", path=tmp_path / "named.npz", channels=named_map(),
                                  trim=None).load()
    check(data, signals_si)
    order = ["time", "delta", "alpha", "q", "a_z"]
    np.savez(tmp_path / "mat.npz", fdata=np.column_stack([rec[k] for k in order]))
    cmap = {k: {"column": i + 1, "unit": RECORDED_UNITS[k][0]} for i, k in enumerate(order)}
    data = aeframe.get_datasource("flight-file", path=tmp_path / "mat.npz", channels=cmap,
                                  variable="fdata", trim=None).load()
    check(data, signals_si)


def test_mat_named_variables_and_sidpac_fdata(tmp_path, signals_si):
    rec = recorded(signals_si)
    # named variables, saved as MATLAB column vectors
    scipy.io.savemat(tmp_path / "named.mat", {f"{k}_rec": v[:, None] for k, v in rec.items()})
    data = aeframe.get_datasource("flight-file", path=tmp_path / "named.mat", channels=named_map(),
                                  trim=None).load()
    check(data, signals_si)
    # SIDPAC habit: one fdata matrix, a column map (1-based), extra unused columns
    cols = {1: "time", 3: "alpha", 4: "q", 7: "a_z", 9: "delta"}
    M = np.zeros((N, 10))
    for c, k in cols.items():
        M[:, c - 1] = rec[k]
    scipy.io.savemat(tmp_path / "sidpac.mat", {"fdata": M, "note": "x"})
    cmap = {k: {"column": c, "unit": RECORDED_UNITS[k][0]} for c, k in cols.items()}
    data = aeframe.get_datasource("flight-file", path=tmp_path / "sidpac.mat", channels=cmap,
                                  variable="fdata", trim=None).load()
    check(data, signals_si)
    # a file holding a single matrix needs no variable name
    scipy.io.savemat(tmp_path / "single.mat", {"fdata": M})
    data = aeframe.get_datasource("flight-file", path=tmp_path / "single.mat", channels=cmap,
                                  trim=None).load()
    check(data, signals_si)


def test_channel_map_from_toml_and_scale(tmp_path, signals_si):
    rec = {f"{k}_rec": v for k, v in recorded(signals_si).items()}
    rec["a_z_rec"] = -rec["a_z_rec"]                      # recorded positive up
    write_csv(tmp_path / "f.csv", rec)
    lines = ["[channels]"]
    for k, (u, _) in RECORDED_UNITS.items():
        extra = ", scale = -1.0" if k == "a_z" else ""
        lines.append(f'{k} = {{ column = "{k}_rec", unit = "{u}"{extra} }}')
    (tmp_path / "map.toml").write_text("\n".join(lines) + "\n")
    data = aeframe.get_datasource("flight-file", path=tmp_path / "f.csv",
                                  channels=tmp_path / "map.toml", trim=None).load()
    check(data, signals_si)


def test_initial_trim_without_a_window_is_a_named_error(tmp_path, signals_si):
    rec = {f"{k}_rec": v for k, v in recorded(signals_si).items()}
    write_csv(tmp_path / "f.csv", rec)
    src = aeframe.get_datasource("flight-file", path=tmp_path / "f.csv", channels=named_map(),
                                 trim="initial", trim_duration=None)
    with pytest.raises(InputError, match="trim_duration"):    # was a TypeError traceback
        src.load()
    mean = aeframe.get_datasource("flight-file", path=tmp_path / "f.csv", channels=named_map(),
                                  trim="mean", trim_duration=None).load()
    np.testing.assert_allclose(mean.outputs.mean(axis=0), 0.0, atol=1e-12)


def test_trim_removal_and_window(tmp_path, signals_si):
    rec = {f"{k}_rec": v for k, v in recorded(signals_si).items()}
    write_csv(tmp_path / "f.csv", rec)
    data = aeframe.get_datasource("flight-file", path=tmp_path / "f.csv", channels=named_map(),
                                  trim="initial", trim_duration=1.0, start=0.5, stop=6.0).load()
    assert np.isclose(data.t[0], 0.5) and np.isclose(data.t[-1], 6.0)
    sel = (signals_si["time"] >= 0.5 - 1e-9) & (signals_si["time"] <= 6.0 + 1e-9)
    m = int(round(FS))
    for j, c in enumerate(("alpha", "q", "a_z")):
        x = signals_si[c][sel]
        np.testing.assert_allclose(data.outputs[:, j], x - x[:m].mean(), atol=1e-12)
        assert np.isclose(data.metadata["trim"][c], x[:m].mean())


# -- bad files: each with its named error -------------------------------------------------------

def _bad(tmp_path, rec, cmap=None, name="f.csv", **kw):
    write_csv(tmp_path / name, rec)
    return aeframe.get_datasource("flight-file", path=tmp_path / name,
                                  channels=cmap or named_map(), trim=None, **kw)


@pytest.fixture
def rec_cols(signals_si):
    return {f"{k}_rec": v.copy() for k, v in recorded(signals_si).items()}


def test_missing_channel(tmp_path, rec_cols):
    del rec_cols["q_rec"]
    with pytest.raises(DataError, match="missing channel 'q'") as e:
        _bad(tmp_path, rec_cols).load()
    assert e.value.field == "channels.q" and "f.csv" in str(e.value)
    cmap = {**named_map(), "alpha": {"column": 42, "unit": "deg"}}
    with pytest.raises(DataError, match="42") as e:
        _bad(tmp_path, {**rec_cols, "q_rec": rec_cols["alpha_rec"]}, cmap).load()
    assert e.value.field == "channels.alpha.column"


def test_nan_sample(tmp_path, rec_cols):
    rec_cols["alpha_rec"][17] = np.nan
    with pytest.raises(DataError, match="NaN") as e:
        _bad(tmp_path, rec_cols).load()
    assert e.value.field == "alpha"


def test_non_monotonic_time(tmp_path, rec_cols):
    rec_cols["time_rec"][[10, 11]] = rec_cols["time_rec"][[11, 10]]
    with pytest.raises(DataError, match="not strictly increasing") as e:
        _bad(tmp_path, rec_cols).load()
    assert e.value.field == "t"


def test_irregular_time(tmp_path, rec_cols):
    rec_cols["time_rec"][200:] += 0.005
    with pytest.raises(DataError, match="irregular sampling") as e:
        _bad(tmp_path, rec_cols).load()
    assert e.value.field == "t"


def test_length_mismatch(tmp_path, rec_cols):
    arrays = dict(rec_cols)
    arrays["q_rec"] = arrays["q_rec"][:-3]
    np.savez(tmp_path / "f.npz", **arrays)
    with pytest.raises(DataError, match="lengths differ") as e:
        aeframe.get_datasource("flight-file", path=tmp_path / "f.npz", channels=named_map()).load()
    assert e.value.field == "channels.q"
    scipy.io.savemat(tmp_path / "f.mat", arrays)
    with pytest.raises(DataError, match="lengths differ"):
        aeframe.get_datasource("flight-file", path=tmp_path / "f.mat", channels=named_map()).load()


def test_bad_unit(tmp_path, rec_cols):
    cmap = {**named_map(), "q": {"column": "q_rec", "unit": "furlong/s"}}
    with pytest.raises(DataError, match="unknown unit 'furlong/s'") as e:
        _bad(tmp_path, rec_cols, cmap).load()
    assert e.value.field == "channels.q.unit"
    cmap = {**named_map(), "q": {"column": "q_rec", "unit": "Hz"}}     # not a pitch-rate unit
    with pytest.raises(DataError, match="unknown unit"):
        _bad(tmp_path, rec_cols, cmap).load()


def test_malformed_files_and_maps(tmp_path, rec_cols):
    with pytest.raises(DataError, match="not found"):
        aeframe.get_datasource("flight-file", path=tmp_path / "nope.csv").load()
    (tmp_path / "f.xlsx").write_text("x")
    with pytest.raises(DataError, match="unknown file type"):
        aeframe.get_datasource("flight-file", path=tmp_path / "f.xlsx").load()
    with pytest.raises(DataError, match="unknown channel 'beta'"):
        _bad(tmp_path, rec_cols, {**named_map(), "beta": "alpha_rec"}).load()
    (tmp_path / "ragged.csv").write_text("a,b\n1,2\n3\n")
    with pytest.raises(DataError, match="line 3"):
        aeframe.get_datasource("flight-file", path=tmp_path / "ragged.csv",
                               channels={"delta": "a", "alpha": "b"}, sample_rate=10).load()
    rec = dict(rec_cols)
    del rec["time_rec"]
    cmap = {k: v for k, v in named_map().items() if k != "time"}
    with pytest.raises(DataError, match="no time channel"):
        _bad(tmp_path, rec, cmap).load()
    data = _bad(tmp_path, rec, cmap, sample_rate=FS).load()            # a sample rate will do
    assert np.isclose(data.dt, 1 / FS)


# -- the real recordings -----------------------------------------------------------------------

HFB_MAP = {"time": 1, "delta": {"column": 2, "unit": "rad"}, "alpha": {"column": 6, "unit": "rad"},
           "q": {"column": 8, "unit": "rad/s"}, "a_z": {"column": 11, "unit": "m/s^2"}}
ATTAS_MAP = {"time": 1, "delta": {"column": 22, "unit": "deg"},
             "alpha": {"column": 13, "unit": "deg"}, "q": {"column": 8, "unit": "deg/s"},
             "a_z": {"column": 4, "unit": "m/s^2"}}


@pytest.mark.skipif(not (FLIGHT / "hfb320_1_10.asc").is_file(), reason="flight data absent")
def test_hfb320_recording():
    path = FLIGHT / "hfb320_1_10.asc"
    raw = aeframe.get_datasource("flight-file", path=path, channels=HFB_MAP, trim=None).load()
    assert raw.t.size == 601 and np.isclose(raw.dt, 0.1, rtol=1e-5)
    # column 11 is the vertical acceleration (about -1 g in level flight), column 12 the lateral
    # one (about 0): the README's warning about swapped labels does not apply to these columns
    assert abs(np.mean(raw.outputs[:, 2]) + 1.0) < 0.05
    lateral = aeframe.get_datasource("flight-file", path=path,
                                     channels={**HFB_MAP, "a_z": {"column": 12, "unit": "m/s^2"}},
                                     trim=None).load()
    assert abs(np.mean(lateral.outputs[:, 2])) < 0.05
    # angles in radians: trim alpha of a few degrees
    assert 0.05 < np.mean(raw.outputs[:4, 0]) < 0.2
    data = aeframe.get_datasource("flight-file", path=path, channels=HFB_MAP).load()
    assert abs(np.mean(data.outputs[:10, 2])) < 0.02          # trim removed


@pytest.mark.skipif(not (FLIGHT / "fAttasElv1.mat").is_file(), reason="flight data absent")
def test_attas_recording():
    path = FLIGHT / "fAttasElv1.mat"
    assert scipy.io.loadmat(path)["fAttasElv1"].shape == (626, 45)
    raw = aeframe.get_datasource("flight-file", path=path, channels=ATTAS_MAP, trim=None).load()
    assert raw.t.size == 626 and np.isclose(raw.dt, 0.04, rtol=1e-5)
    # degrees converted: alpha of a few degrees is a few hundredths of a radian
    assert 0.0 < np.mean(raw.outputs[:, 0]) < 0.1
    assert abs(np.mean(raw.outputs[:, 2]) + 1.0) < 0.05        # az about -1 g
    m = scipy.io.loadmat(path)["fAttasElv1"]
    np.testing.assert_allclose(raw.outputs[:, 1], np.deg2rad(m[:, 7]))
    np.testing.assert_allclose(raw.inputs[:, 0], np.deg2rad(m[:, 21]))


def test_recorded_flight_example_without_data(tmp_path, capsys):
    assert load_example("recorded_flight").main(["--data", str(tmp_path / "absent")]) == 0
    assert "nothing to do" in capsys.readouterr().out


@pytest.mark.skipif(not (FLIGHT / "hfb320_1_10.asc").is_file(), reason="flight data absent")
def test_recorded_flight_example(capsys):
    """Two estimators in two domains on one real record: their moment derivatives agree within
    their combined uncertainty, and have the signs of a statically stable, damped aircraft."""
    res = load_example("recorded_flight").run(FLIGHT)
    fd, ekf = res["fd-mle"], res["ekf"]
    assert fd.parameter_names == ["Cz_alpha", "Cm_alpha", "Cm_q", "Cm_delta"]
    for n in ("Cm_alpha", "Cm_q", "Cm_delta"):
        assert abs(fd.estimates[n] - ekf.estimates[n]) < 3 * np.hypot(fd.std[n], ekf.std[n]), n
        assert fd.estimates[n] < 0 and fd.std[n] < 0.2 * abs(fd.estimates[n])
    assert fd.estimates["Cz_alpha"] < 0
    assert "fd-mle" in capsys.readouterr().out


def test_channel_map_units_are_the_models_units():
    # flight-file converts to these units; the models' outputs are in statespace's
    from aeframe.aero.equations import INPUT_NAMES, INPUT_UNITS, OUTPUT_NAMES, OUTPUT_UNITS
    from aeframe_plugins.timedomain import CHANNELS
    for name, unit in zip(OUTPUT_NAMES + INPUT_NAMES, OUTPUT_UNITS + INPUT_UNITS, strict=True):
        assert CHANNELS[name][1] == unit


def test_float32_time_is_accepted_as_uniform(tmp_path, rec_cols):
    """Times stored in single precision with a large offset (time of day) jitter by several per
    cent of a sample: read as the uniform grid, with a note."""
    t = (40000.0 + rec_cols["time_rec"]).astype(np.float32).astype(float)
    jitter = np.max(np.abs(np.diff(t) - 1 / FS)) * FS
    assert 0.02 < jitter < 0.5            # what float32 does to 40000 s + k / 50 Hz
    rec_cols["time_rec"] = t
    data = _bad(tmp_path, rec_cols).load()
    np.testing.assert_allclose(np.diff(data.t), (t[-1] - t[0]) / (t.size - 1), rtol=1e-8)
    assert any("accepted as uniform" in n for n in data.metadata["notes"])


def test_time_gap_names_the_fix(tmp_path, rec_cols):
    rec_cols["time_rec"][150:] += 0.6 / FS
    with pytest.raises(DataError, match="irregular sampling") as e:
        _bad(tmp_path, rec_cols).load()
    assert "sample_rate=" in e.value.fix and 'time = {column = "t"}' in e.value.fix


def test_trim_zero_keeps_a_rates_mean(tmp_path):
    """``trim_zero``: the named channels keep their trim-window mean (steady flight has q = 0);
    every other channel loses it; an unknown name is a DataError naming the field."""
    t = np.arange(0.0, 10.0, 0.1)
    q = 0.01 + 0.02 * np.sin(t)
    alpha = 0.05 + 0.001 * t
    path = tmp_path / "rec.csv"
    np.savetxt(path, np.column_stack([t, 0.01 * np.ones_like(t), alpha, q]), delimiter=",",
               header="t,de,al,qq", comments="")
    chans = {"time": {"column": "t"}, "delta": {"column": "de"}, "alpha": {"column": "al"},
             "q": {"column": "qq"}}
    base = dict(path=path, channels=chans, check_ranges=False)
    data = aeframe.get_datasource("flight-file", trim_zero=["q"], **base).load()
    iq, ia = data.output_names.index("q"), data.output_names.index("alpha")
    np.testing.assert_allclose(data.outputs[:, iq], q)                # kept
    np.testing.assert_allclose(data.outputs[:, ia], alpha - alpha[:10].mean())
    assert data.metadata["trim"]["q"] == 0.0
    assert data.metadata["trim_kept"]["q"] == pytest.approx(q[:10].mean())   # the gyro's bias
    assert data.metadata["trim"]["alpha"] == pytest.approx(alpha[:10].mean())
    one = aeframe.get_datasource("flight-file", trim_zero="q", **base).load()   # one name
    np.testing.assert_array_equal(one.outputs, data.outputs)
    plain = aeframe.get_datasource("flight-file", **base).load()
    np.testing.assert_allclose(plain.outputs[:, iq], q - q[:10].mean())
    with pytest.raises(DataError, match="trim_zero") as err:
        aeframe.get_datasource("flight-file", trim_zero=["r"], **base).load()
    assert "q" in str(err.value)
    with pytest.raises(InputError, match="trim_zero"):
        aeframe.get_datasource("flight-file", trim=None, trim_zero=["q"], **base).load()
    for bad in (["alpha"], ["delta"]):     # a trim that is not zero in steady flight
        with pytest.raises(DataError, match="not zero in steady flight") as err:
            aeframe.get_datasource("flight-file", trim_zero=bad, **base).load()
        assert err.value.field == "trim_zero" and "q_dot" in err.value.fix
    for bad in (5, [1]):
        with pytest.raises(InputError, match="list of channel names") as err:
            aeframe.get_datasource("flight-file", trim_zero=bad, **base).load()
        assert err.value.field == "trim_zero"
