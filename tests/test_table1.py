"""The main job: Table 1 on the shipped example aircraft, checked against the note's own numbers."""

from __future__ import annotations

import csv
import json
import tomllib
from importlib import resources

import numpy as np
import pytest

import aeframe
import aeframe.cli
from aeframe.core.parameters import RIGID_DERIVATIVES
from aeframe.studies.table1 import PAPER, compute_table1


@pytest.fixture(scope="module")
def table():
    return compute_table1()


@pytest.fixture(scope="module")
def calibration():
    return json.loads(resources.files("aeframe").joinpath("data", "calibration.json").read_text())


def test_true_column_is_the_note_with_czq_negative():
    ac = aeframe.load_aircraft("c2")
    assert ac.derivatives == pytest.approx(PAPER["true"], abs=0)
    assert ac.derivatives["Cz_q"] == -14.70


@pytest.mark.parametrize("config", ["C2", "C3"])
def test_eq4_columns_meet_documented_residuals(config, calibration):
    """The calibration targets: Eq. (4) with all modes folded in reproduces the note's columns."""
    eq = aeframe.equivalent_derivatives(aeframe.load_aircraft(config.lower()))
    documented = calibration["configurations"][config]["residual"]
    for p in RIGID_DERIVATIVES:
        resid = eq[p] - PAPER[f"eq4_{config}"][p]
        assert abs(resid) <= max(2 * abs(documented[p]), 1e-6), p
        assert abs(resid) < 5e-4, p      # the note prints 3-4 significant digits


def test_c3_is_c2_with_lower_frequencies_only():
    text = {k: tomllib.loads(resources.files("aeframe").joinpath("data", f"{k}.toml").read_text())
            for k in ("c2", "c3")}
    m2, m3 = text["c2"]["modes"], text["c3"]["modes"]
    assert len(m2) == len(m3) == 4
    for a, b in zip(m2, m3, strict=True):
        assert b["omega"]["value"] < a["omega"]["value"]
        for key in a:
            if key not in ("omega", "name"):
                assert a[key] == b[key], key
    for sec in ("flight", "mass", "geometry", "derivatives"):
        assert text["c2"][sec] == text["c3"][sec]


@pytest.mark.parametrize("name", ["c2", "c3"])
def test_example_aircraft_stable_lightly_damped(name):
    ac = aeframe.load_aircraft(name)
    poles = aeframe.get_model("full", ac).statespace().poles()
    assert np.all(poles.real < 0)
    assert all(m.zeta == pytest.approx(0.02) for m in ac.modes)
    if name == "c2":
        w = sorted(m.omega for m in ac.modes)
        assert 12 <= w[0] <= w[1] <= 14 and 21 <= w[2] <= w[3] <= 22


def test_case1_recovers_truth(table):
    for p in RIGID_DERIVATIVES:
        assert table.values["all_modes_C2"][p] == pytest.approx(PAPER["true"][p], rel=1e-6)


def test_rigid_model_error_larger_for_c3(table):
    for p in RIGID_DERIVATIVES:
        assert abs(table.error_percent("rigid_C3", p)) > abs(table.error_percent("rigid_C2", p)), p


def test_residualized_model_recovers_truth_better_than_rigid(table):
    """The residualized model carries Eq. (4) itself, so its rigid derivatives are closer to the truth."""
    for cfg in ("C2", "C3"):
        err_res = [abs(table.values[f"residualized_{cfg}"][p] - PAPER["true"][p]) for p in RIGID_DERIVATIVES]
        err_rig = [abs(table.values[f"rigid_{cfg}"][p] - PAPER["true"][p]) for p in RIGID_DERIVATIVES]
        assert sum(err_res) < sum(err_rig)


def test_cli_writes_table_files(tmp_path, capsys):
    assert aeframe.cli.main(["table1", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "Cz_alpha" in out and "Eq.(4) C3" in out
    with open(tmp_path / "table1.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:9] == ["parameter", "true", "all_modes_C2", "modes_1_2_C2", "mode_1_C2", "rigid_C2",
                           "rigid_C3", "eq4_C2", "eq4_C3"]
    assert [r[0] for r in rows[1:]] == list(RIGID_DERIVATIVES)
    by = {r[0]: dict(zip(rows[0], r, strict=True)) for r in rows[1:]}
    assert float(by["Cz_q"]["true"]) == -14.70
    assert float(by["Cz_delta"]["eq4_C3"]) == pytest.approx(0.363, abs=5e-4)
    assert (tmp_path / "table1.md").read_text().count("|") > 50
    png = (tmp_path / "fig1.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_cli_unwritable_output_is_a_named_error(capsys):
    assert aeframe.cli.main(["table1", "--out", "/proc/aeframe-cannot-write-here", "--no-figure"]) == 1
    err = capsys.readouterr().err
    assert "aeframe table1: error:" in err and "/proc/aeframe-cannot-write-here" in err
    assert "Traceback" not in err
