"""Bad input files give named errors (file, field, fix); good ones round-trip.

Aircraft TOML (:func:`aeframe.load_aircraft`) and frequency-response files (CSV / NPZ,
:mod:`aeframe_plugins.datasources`), plus ``aeframe aircraft show``.
"""

from __future__ import annotations

import copy
import re

import numpy as np
import pytest

import aeframe
from aeframe.cli import main as cli_main
from aeframe.core.errors import AircraftError, DataError, InputError
from aeframe_plugins.datasources import read_frequency_file, write_frequency_file


# ---------------------------------------------------------------------------------------------
# aircraft TOML
# ---------------------------------------------------------------------------------------------
def _edit(spec, path, value):
    """Set (or with value=DELETE remove) a nested entry: path like ("modes", 0, "zeta")."""
    obj = spec
    for key in path[:-1]:
        obj = obj[key]
    if value is DELETE:
        del obj[path[-1]]
    else:
        obj[path[-1]] = value


DELETE = object()

SPEC_ERRORS = [
    # (what, path, new value, field the message must name)
    ("missing key", ("derivatives", "Cm_q"), DELETE, "derivatives.Cm_q"),
    ("missing quantity", ("flight", "airspeed"), DELETE, "flight.airspeed"),
    ("missing section", ("geometry",), DELETE, "geometry"),
    ("missing mode key", ("modes", 1, "C_q"), DELETE, "modes[2].C_q"),
    ("unknown top key", ("colour",), "red", "colour"),
    ("unknown flight key", ("flight", "speed"), (100.0, "m/s"), "flight.speed"),
    ("unknown derivative", ("derivatives", "Cy_beta"), 0.1, "derivatives.Cy_beta"),
    ("unknown mode key", ("modes", 0, "omgea"), (15.0, "rad/s"), "modes[1].omgea"),
    ("wrong type", ("derivatives", "Cz_alpha"), "large", "derivatives.Cz_alpha"),
    ("bool is not a number", ("modes", 0, "zeta"), True, "modes[1].zeta"),
    ("wrong list type", ("modes", 0, "C_eta"), "none", "modes[1].C_eta"),
    ("wrong list items", ("modes", 1, "C_etadot"), ["a", "b"], "modes[2].C_etadot"),
    ("name not a string", ("modes", 0, "name"), 3, "modes[1].name"),
    ("unit missing", ("flight", "density"), 1.2, "flight.density"),
    ("unknown unit", ("flight", "airspeed"), (100.0, "furlong/fortnight"), "flight.airspeed.unit"),
    ("wrong-dimension unit", ("geometry", "chord"), (3.0, "kg"), "geometry.chord.unit"),
    ("non-positive mass", ("mass", "mass"), (-2.0e4, "kg"), "mass.mass"),
    ("zero inertia", ("mass", "pitch_inertia"), (0.0, "kg*m^2"), "mass.pitch_inertia"),
    ("zero generalized mass", ("modes", 1, "generalized_mass"), (0.0, "kg*m^2"),
     "modes[2].generalized_mass"),
    ("negative frequency", ("modes", 0, "omega"), (-15.0, "rad/s"), "modes[1].omega"),
    ("C_eta length", ("modes", 0, "C_eta"), [-0.3, 0.1, 0.0], "modes[1].C_eta"),
    ("C_etadot length", ("modes", 1, "C_etadot"), [0.1], "modes[2].C_etadot"),
    ("zeta above range", ("modes", 1, "zeta"), 1.5, "modes[2].zeta"),
    ("zeta below range", ("modes", 0, "zeta"), -0.01, "modes[1].zeta"),
    ("static divergence", ("modes", 0, "C_eta"), [6.0, 0.1], "modes[1].omega"),
]


@pytest.mark.parametrize("what,path,value,field", SPEC_ERRORS, ids=[e[0] for e in SPEC_ERRORS])
def test_malformed_aircraft_names_file_and_field(what, path, value, field, tiny_spec, to_toml,
                                                 tmp_path):
    spec = copy.deepcopy(tiny_spec)
    _edit(spec, path, value)
    f = tmp_path / "bad_aircraft.toml"
    f.write_text(to_toml(spec), encoding="utf-8")
    with pytest.raises(AircraftError) as info:
        aeframe.load_aircraft(f)
    msg = str(info.value)
    assert str(f) in msg and f"field '{field}'" in msg, msg
    assert info.value.field == field and info.value.source == str(f)
    assert "Fix:" in msg


def test_nan_in_toml_is_rejected(tiny_spec, to_toml, tmp_path):
    text = to_toml(tiny_spec).replace("Cm_alpha = -0.9", "Cm_alpha = nan")
    assert "nan" in text
    with pytest.raises(AircraftError, match=r"derivatives\.Cm_alpha"):
        aeframe.parse_aircraft(text, source="x.toml")


def test_toml_syntax_error_names_the_file(tiny_spec, to_toml, tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text(to_toml(tiny_spec).replace("[mass]", "[mass"), encoding="utf-8")
    with pytest.raises(AircraftError, match="broken.toml.*not valid TOML.*line"):
        aeframe.load_aircraft(f)


def test_unknown_aircraft_name_lists_builtins():
    with pytest.raises(AircraftError, match="c2, c3"):
        aeframe.load_aircraft("c7")


def test_gravity_is_optional(tiny_spec, to_toml):
    del tiny_spec["flight"]["gravity"]
    assert aeframe.parse_aircraft(to_toml(tiny_spec)).gravity == 9.80665


def test_aircraft_toml_round_trip(tiny, omega):
    again = aeframe.parse_aircraft(tiny.to_toml(), source="again")
    assert again.derivatives == tiny.derivatives and again.n_modes == tiny.n_modes
    np.testing.assert_array_equal(aeframe.get_model("full", again).statespace().A,
                                  aeframe.get_model("full", tiny).statespace().A)


@pytest.mark.parametrize("name", ["c2", "c3"])
def test_aircraft_show_prints_F_of_every_mode(name, capsys):
    """F_i = (2 M_i w_i^2 / (rho u^2 S c) - C^{eta_i}_{eta_i})^-1 computed here from the loaded data."""
    ac = aeframe.load_aircraft(name)
    assert cli_main(["aircraft", "show", name]) == 0
    out = capsys.readouterr().out
    header = next(i for i, line in enumerate(out.splitlines()) if re.search(r"\bF\s*$", line))
    rows = out.splitlines()[header + 1: header + 1 + ac.n_modes]
    assert len(rows) == ac.n_modes
    for i, (m, row) in enumerate(zip(ac.modes, rows, strict=True)):
        assert m.name in row
        F = 1.0 / (2 * m.generalized_mass * m.omega**2 / (ac.density * ac.airspeed**2 * ac.wing_area
                                                          * ac.chord) - m.C_eta[i])
        assert float(row.split()[-1]) == pytest.approx(F, abs=6e-5), row


def test_aircraft_show_bad_file_is_an_error_exit(tmp_path, capsys):
    assert cli_main(["aircraft", "show", str(tmp_path / "none.toml")]) == 1
    assert "none.toml" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# frequency files
# ---------------------------------------------------------------------------------------------
@pytest.fixture
def fdata(tiny):
    return aeframe.get_datasource("simulated-frequency", aircraft=tiny, n_freq=12,
                                  noise_std={"alpha": 1e-3, "q": 2e-3, "a_z": 3e-3}, seed=2).load()


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_frequency_file_round_trip(suffix, fdata, tmp_path):
    path = write_frequency_file(fdata, tmp_path / f"resp{suffix}")
    back = read_frequency_file(path)
    np.testing.assert_array_equal(back.omega, fdata.omega)
    np.testing.assert_array_equal(back.response, fdata.response)
    np.testing.assert_array_equal(back.noise_std, fdata.noise_std)
    assert back.output_names == fdata.output_names and back.input_names == ["delta"]
    via_plugin = aeframe.get_datasource("frequency-file", path=path, outputs=["a_z", "q"]).load()
    np.testing.assert_array_equal(via_plugin.response[:, 0], fdata.response[:, 2])
    assert via_plugin.output_names == ["a_z", "q"]


def test_frequency_file_without_noise_round_trips(tiny, tmp_path):
    d = aeframe.get_datasource("simulated-frequency", aircraft=tiny, n_freq=5).load()
    for suffix in (".csv", ".npz"):
        back = read_frequency_file(write_frequency_file(d, tmp_path / f"clean{suffix}"))
        assert back.noise_std is None
        np.testing.assert_array_equal(back.response, d.response)


def test_csv_magnitude_phase_and_hz_columns(tmp_path):
    f = tmp_path / "bode.csv"
    f.write_text("# Bode form\nfrequency_hz,q_mag_db,q_phase_deg\n0.5,20,-90\n1.0,0,180\n")
    d = read_frequency_file(f)
    np.testing.assert_allclose(d.omega, [np.pi, 2 * np.pi])
    np.testing.assert_allclose(d.response[:, 0, 0], [-10j, -1.0], atol=1e-12)


def _csv(tmp_path, text, name="resp.csv"):
    f = tmp_path / name
    f.write_text(text, encoding="utf-8")
    return f


GOOD_HEADER = "omega,alpha_re,alpha_im,q_re,q_im\n"
CSV_ERRORS = [
    ("NaN response", GOOD_HEADER + "1,0.1,0.2,0.3,0.4\n2,nan,0.2,0.3,0.4\n", "response"),
    ("NaN frequency", GOOD_HEADER + "nan,0.1,0.2,0.3,0.4\n2,0.1,0.2,0.3,0.4\n", "omega"),
    ("unsorted", GOOD_HEADER + "2,0.1,0.2,0.3,0.4\n1,0.1,0.2,0.3,0.4\n", "omega"),
    ("duplicate frequency", GOOD_HEADER + "1,0.1,0.2,0.3,0.4\n1,0.1,0.2,0.3,0.4\n", "omega"),
    ("zero frequency", GOOD_HEADER + "0,0.1,0.2,0.3,0.4\n1,0.1,0.2,0.3,0.4\n", "omega"),
    ("negative frequency", GOOD_HEADER + "-1,0.1,0.2,0.3,0.4\n1,0.1,0.2,0.3,0.4\n", "omega"),
    ("ragged row", GOOD_HEADER + "1,0.1,0.2,0.3,0.4\n2,0.1,0.2,0.3\n", "line 3"),
    ("not a number", GOOD_HEADER + "1,0.1,0.2,0.3,0.4\n2,0.1,abc,0.3,0.4\n", "alpha_im"),
    ("missing partner", "omega,alpha_re,q_re,q_im\n1,0.1,0.3,0.4\n2,0.1,0.3,0.4\n", "alpha_im"),
    ("no frequency column", "w,alpha_re,alpha_im\n1,0.1,0.2\n2,0.1,0.2\n", "omega"),
    ("no response columns", "omega,x\n1,0.1\n2,0.2\n", "header"),
    ("bad noise std", "omega,q_re,q_im,q_std\n1,0.1,0.2,0.01\n2,0.1,0.2,-1\n", "noise_std"),
]


@pytest.mark.parametrize("what,text,field", CSV_ERRORS, ids=[e[0] for e in CSV_ERRORS])
def test_malformed_csv_names_file_and_field(what, text, field, tmp_path):
    f = _csv(tmp_path, text)
    with pytest.raises(DataError) as info:
        read_frequency_file(f)
    msg = str(info.value)
    assert str(f) in msg and f"field '{field}'" in msg, msg


def test_missing_channel_names_it(tmp_path):
    f = _csv(tmp_path, GOOD_HEADER + "1,0.1,0.2,0.3,0.4\n2,0.1,0.2,0.3,0.4\n")
    with pytest.raises(DataError, match=r"a_z"):
        read_frequency_file(f, outputs=["alpha", "q", "a_z"])
    with pytest.raises(DataError, match=r"a_z"):
        read_frequency_file(write_frequency_file(read_frequency_file(f), tmp_path / "r.npz"),
                            outputs=["a_z"])


def test_too_short_unknown_type_and_missing_file(tmp_path):
    with pytest.raises(DataError, match="two data rows"):
        read_frequency_file(_csv(tmp_path, GOOD_HEADER + "1,0.1,0.2,0.3,0.4\n"))
    with pytest.raises(DataError, match=r"\.xlsx"):
        read_frequency_file(_csv(tmp_path, "x", name="resp.xlsx"))
    with pytest.raises(DataError, match="not found"):
        read_frequency_file(tmp_path / "absent.csv")


def _npz(tmp_path, **arrays):
    f = tmp_path / "resp.npz"
    np.savez(f, **arrays)
    return f


def _good_npz_arrays():
    w = np.array([1.0, 2.0, 3.0])
    return {"omega": w, "response": np.ones((3, 2, 1), complex), "output_names": np.array(["alpha", "q"])}


NPZ_ERRORS = [
    ("missing response", {"response": None}, "response"),
    ("missing omega", {"omega": None}, "omega"),
    ("missing names", {"output_names": None}, "output_names"),
    ("shape mismatch", {"response": np.ones((4, 2, 1), complex)}, "response"),
    ("names mismatch", {"output_names": np.array(["alpha", "q", "a_z"])}, "output_names"),
    ("NaN", {"response": np.array([[[1]], [[np.nan]], [[1]]]) * np.ones((3, 2, 1))}, "response"),
    ("unsorted", {"omega": np.array([1.0, 3.0, 2.0])}, "omega"),
    ("non-positive", {"omega": np.array([0.0, 1.0, 2.0])}, "omega"),
    ("noise shape", {"noise_std": np.ones((3, 5, 1))}, "noise_std"),
]


@pytest.mark.parametrize("what,change,field", NPZ_ERRORS, ids=[e[0] for e in NPZ_ERRORS])
def test_malformed_npz_names_file_and_field(what, change, field, tmp_path):
    arrays = _good_npz_arrays()
    for k, v in change.items():
        if v is None:
            del arrays[k]
        else:
            arrays[k] = v
    f = _npz(tmp_path, **arrays)
    with pytest.raises(DataError) as info:
        read_frequency_file(f)
    msg = str(info.value)
    assert str(f) in msg and f"field '{field}'" in msg, msg


def test_npz_that_is_not_an_archive(tmp_path):
    f = tmp_path / "junk.npz"
    f.write_bytes(b"not a zip file")
    with pytest.raises(DataError, match="junk.npz"):
        read_frequency_file(f)


@pytest.mark.parametrize("grid", [{"n_freq": 1}, {"omega_min": 10.0, "omega_max": 1.0},
                                  {"omega_min": 0.0}, {"n_freq": "many"}])
def test_bad_simulated_frequency_grid_is_rejected_on_construction(grid):
    # on construction, so that a study's option check (which only constructs) catches it
    with pytest.raises(InputError, match="omega_min < omega_max"):
        aeframe.get_datasource("simulated-frequency", **grid)
