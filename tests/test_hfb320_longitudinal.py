"""The longitudinal model on the whole 60 s HFB-320 record (../shared/data/flight, skipped when
absent), against the textbook's output-error estimates of the same record.

Reference (R. V. Jategaonkar, *Flight Vehicle System Identification*, the book's four-state
output-error model of hfb320_1_10 with lift/drag coefficients depending on V and thrust from
the record; white-noise Cramér-Rao bounds): Cm_alpha -1.002 +- 0.009, Cm_q -27.06 +- 0.68,
Cm_delta -1.437 +- 0.017. Cm's derivatives correspond one to one (same alpha, same q c/2V).
The tolerance is two combined standard errors (the book's and the estimator's own reported
bound): the two are independent fits of different model structures (nonlinear vs linearized
about the trim, measured vs constant thrust) to the same data, see docs/aircraft_file.md.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import aeframe
from conftest import FLIGHT

RECORD = FLIGHT / "hfb320_1_10.asc"
EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "aircraft"
BOOK = {"Cm_alpha": (-1.002, 0.009), "Cm_q": (-27.06, 0.68), "Cm_delta": (-1.437, 0.017)}
#: the book's lift model has no pitch-rate or elevator term
FIXED = {"Cz_q": 0.0, "Cz_delta": 0.0}

pytestmark = pytest.mark.skipif(not RECORD.is_file(), reason="flight data absent")


def _data():
    return aeframe.get_datasource("flight-file", path=RECORD,
                                  channels=EXAMPLES / "hfb320_channels.toml",
                                  aircraft=EXAMPLES / "hfb320.toml", trim="initial",
                                  band=(0.1, 8.0)).load()


def _model():
    return aeframe.get_model("rigid", EXAMPLES / "hfb320.toml", rigid_body="longitudinal",
                             fixed=list(FIXED), values=FIXED)


def _agrees(res):
    # against the book's white bounds with the estimator's white bound (the colour-corrected
    # std, the default on recorded data, is larger and would make the check looser)
    std = res.std_crb or res.std
    for n, (ref, se) in BOOK.items():
        assert abs(res.estimates[n] - ref) < 2 * np.hypot(se, std[n]), \
            f"{n}: {res.estimates[n]:.4f} +- {std[n]:.4f} vs book {ref} +- {se}"
        assert std[n] < 0.1 * abs(ref), n
        assert res.std[n] >= 0.999 * std[n], n     # the correction never shrinks the bound


def test_record_reads_all_longitudinal_channels():
    data = _data()
    assert data.output_names == ["alpha", "q", "a_z", "V", "theta", "a_x"]
    trim = data.metadata["trim"]
    assert trim["V"] == pytest.approx(105.98, abs=0.01)            # the aircraft file's airspeed
    assert trim["a_z"] == pytest.approx(-np.cos(0.1027), abs=0.01)   # -g cos(theta), in g
    assert trim["a_x"] == pytest.approx(np.sin(0.1027), abs=0.01)


def test_fdmle_longitudinal_matches_the_book():
    res = aeframe.get_estimator("fd-mle").fit(_model(), _data())
    assert res.converged
    _agrees(res)


@pytest.mark.slow
def test_ekf_longitudinal_matches_the_book():
    """The EKF without process noise, with output biases: time-domain output error in effect.
    The sensor noise by the default noise method, which without process noise to estimate is
    innovation-covariance matching (the innovation-likelihood search drives R too small on this
    six-output record and does not converge: see docs/time_domain.md)."""
    res = aeframe.get_estimator("ekf", biases=True,
                                measurement_noise="estimate").fit(_model(), _data())
    assert res.info["noise_estimation"]["method"] == "matching"
    _agrees(res)


def test_tdmle_longitudinal_matches_the_book_and_fdmle():
    """Time-domain output error (initial state and output biases estimated, colour-corrected
    bounds) on the whole record: within one combined standard error of the book on the moment
    derivatives, and in agreement with fd-mle on the same record within their combined s.e.

    On the white-noise bounds alone the same estimates are 2-3 combined s.e. from the book
    (Cm_alpha -1.036 +- 0.009, Cm_q -29.0 +- 0.7, Cm_delta -1.519 +- 0.019): the residuals are
    coloured (model structure: linear vs the book's nonlinear model, constant thrust), and the
    estimates move by more than the white bound with the input hold and the nuisance
    parameters estimated (docs/aircraft_file.md), so the white bound is not the uncertainty."""
    data = _data()
    td = aeframe.get_estimator("td-mle").fit(_model(), data)
    assert td.converged
    for n, (ref, se) in BOOK.items():
        assert abs(td.estimates[n] - ref) < np.hypot(se, td.std[n]), \
            f"{n}: {td.estimates[n]:.4f} +- {td.std[n]:.4f} vs book {ref} +- {se}"
        assert td.std[n] < 0.15 * abs(ref), n
    assert any("not white" in w for w in td.warnings)      # and it says its residuals are coloured
    fd = aeframe.get_estimator("fd-mle").fit(_model(), data)
    assert fd.covariance_kind == "coloured"                 # both report colour-corrected bounds
    for n in BOOK:
        assert abs(td.estimates[n] - fd.estimates[n]) < np.hypot(td.std[n], fd.std[n]), n


def test_tutorial_script_validates_the_fit(capsys):
    """examples/hfb320_longitudinal.py (docs/aircraft_file.md's tutorial), fd-mle only: the model
    flown through the recorded elevator reproduces the short-period channels."""
    import importlib.util
    path = EXAMPLES.parent / "hfb320_longitudinal.py"
    spec = importlib.util.spec_from_file_location("example_hfb320_longitudinal", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.run(FLIGHT, ekf=False)
    val = res["validation"]
    # better than the trim (fit 0 %) on every channel that the 3-2-1-1 and the pulse drive
    for ch in ("alpha", "q", "a_z", "theta", "a_x"):
        assert val[ch]["fit %"] > 25 and val[ch]["theil"] < 0.35, ch
    assert "fd-mle model flown" in capsys.readouterr().out
