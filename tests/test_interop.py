"""Conversions to the packages aeframe's users already use: python-control (as the oracle) and pandas."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

import aeframe
from aeframe.core.data import FrequencyResponseData
from aeframe.core.errors import DataError
from aeframe.core.optional import MissingDependencyError
from aeframe.studies.report import read_csv, units_sidecar_path, write_csv

control = pytest.importorskip("control")


@pytest.fixture
def model(tiny):
    return aeframe.get_model("full", tiny)


def test_model_to_control_is_the_same_system(model, omega):
    """python-control's own evaluation of the converted system equals aeframe's response."""
    k = len(model.free_names)
    theta = model.theta0 * (1.0 + 0.05 * np.arange(k) / k)      # away from the stored values
    sys_ = model.to_control(theta)
    assert isinstance(sys_, control.StateSpace)
    ss = model.statespace(theta)
    assert sys_.output_labels == ss.output_names
    assert sys_.input_labels == ss.input_names
    assert sys_.state_labels == ss.state_names
    H_ct = np.transpose(control.frd(sys_, omega).frdata, (2, 0, 1))   # -> (freq, out, in)
    H = model.frequency_response(omega, theta)
    np.testing.assert_allclose(H, H_ct, rtol=1e-10, atol=1e-14)
    # poles: python-control's eigenvalue solver vs aeframe's
    np.testing.assert_allclose(np.sort_complex(sys_.poles()), np.sort_complex(ss.poles()),
                               rtol=1e-9)


def test_frequency_data_round_trip_through_control(model, omega):
    frd = control.frd(model.to_control(), omega)
    data = FrequencyResponseData.from_control(frd, output_units=["rad", "rad/s", "g"],
                                              input_units=["rad"])
    assert data.output_names == list(frd.output_labels)
    assert data.output_units == ["rad", "rad/s", "g"]
    np.testing.assert_allclose(data.omega, omega)
    np.testing.assert_allclose(data.response, model.frequency_response(omega), rtol=1e-10)
    back = data.to_control()
    assert isinstance(back, control.FrequencyResponseData)
    np.testing.assert_array_equal(back.frdata, frd.frdata)
    assert back.output_labels == frd.output_labels and back.input_labels == frd.input_labels


def test_fit_on_data_from_control(model, omega):
    """Data made by python-control fit back to the parameters that made them (fd-mle)."""
    truth = dict(zip(model.free_names, model.theta0, strict=True))
    data = FrequencyResponseData.from_control(control.frd(model.to_control(), omega))
    res = aeframe.get_estimator("fd-mle").fit(aeframe.get_model("full", model.aircraft), data)
    for n, v in truth.items():
        assert res.estimates[n] == pytest.approx(v, rel=1e-6), n


def test_from_control_rejects_non_responses():
    with pytest.raises(DataError, match="not a frequency response"):
        FrequencyResponseData.from_control(object())


def test_missing_control_is_a_named_error(model, monkeypatch):
    monkeypatch.setitem(sys.modules, "control", None)      # import control -> ImportError
    with pytest.raises(MissingDependencyError, match="pip install 'control"):
        model.to_control()
    with pytest.raises(ImportError):                       # also an ImportError for callers
        model.to_control()


def test_result_to_dataframe(model, omega):
    pd = pytest.importorskip("pandas")
    data = aeframe.get_datasource("simulated-frequency", aircraft=model.aircraft, omega=omega,
                                  noise_relative=0.02, seed=3).load()
    res = aeframe.get_estimator("fd-mle").fit(model, data)
    truth = model.aircraft.derivatives
    df = res.to_dataframe(true_values=truth)
    assert isinstance(df, pd.DataFrame)
    assert list(df.index) == res.parameter_names and df.index.name == "parameter"
    assert list(df.columns) == ["estimate", "std", "unit", "true", "error"]
    for n in res.parameter_names:
        assert df.loc[n, "estimate"] == res.estimates[n]
        assert df.loc[n, "std"] == res.std[n]
        assert df.loc[n, "error"] == pytest.approx(res.estimates[n] - truth[n], abs=1e-15)
    assert df.loc["Cz_alpha", "unit"] == "1/rad"


def test_study_table_units_sidecar(tmp_path):
    pd = pytest.importorskip("pandas")
    rows = [{"aircraft": "c2", "parameter": "Cz_alpha", "estimate": -2.9, "std": 0.1,
             "converged": True},
            {"aircraft": "c2", "parameter": "omega_1", "estimate": 12.5, "std": 0.2,
             "converged": False}]
    cols = ("aircraft", "parameter", "estimate", "std", "converged")
    path = write_csv(tmp_path / "results.csv", rows, cols)
    side = json.loads(units_sidecar_path(path).read_text())
    assert units_sidecar_path(path).name == "results.units.json"
    assert side["columns"] == {"aircraft": "", "parameter": "", "estimate": "parameter",
                               "std": "parameter", "converged": "bool"}
    assert side["parameters"] == {"Cz_alpha": "1/rad", "omega_1": "rad/s"}
    df = pd.read_csv(path)
    assert list(df.columns) == list(cols)
    assert df["estimate"].tolist() == [-2.9, 12.5]
    assert read_csv(path)[1]["parameter"] == "omega_1"
