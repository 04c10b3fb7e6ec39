"""The longitudinal model on the whole 60 s HFB-320 record (../shared/data/flight, skipped when
absent), against the textbook's output-error estimates of the same record.

Reference (R. V. Jategaonkar, *Flight Vehicle System Identification*, the book's four-state
nonlinear output-error model of hfb320_1_10, lift/drag depending on alpha and V, thrust from the
record; white-noise Cramér-Rao bounds): Cm_alpha -1.002 +- 0.009, Cm_q -27.06 +- 0.68,
Cm_delta -1.437 +- 0.017, reproduced here by an independent implementation of that model
(tests/hfb320_book.py). Cm's derivatives correspond one to one, Cm_q with the book's
normalization q c/2V0 at V0 = 104.67 m/s against aeframe's at the trim speed 105.98 m/s
(a factor 105.98/104.67 on the book's value).

The record's airspeed changes by 8 % (105-113 m/s): with the dynamic pressure held at the trim
(the linearization) the moment derivatives come out ~4 % too large -- the same on a noise-free
simulation of the book's own model, so it is the model structure, not the data;
``dynamic_pressure="measured"`` removes it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import aeframe
import hfb320_book as book
from conftest import FLIGHT, load_example

RECORD = FLIGHT / "hfb320_1_10.asc"
EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "aircraft"
BOOK = {"Cm_alpha": (-1.002, 0.009), "Cm_q": (-27.06, 0.68), "Cm_delta": (-1.437, 0.017)}
#: the book's q c/2V0 (V0 = 104.67 m/s) against aeframe's q c/2V at the trim 105.98 m/s
NORM = {"Cm_alpha": 1.0, "Cm_q": 105.98 / 104.67, "Cm_delta": 1.0}
#: the book's lift model has no pitch-rate or elevator term
FIXED = {"Cz_q": 0.0, "Cz_delta": 0.0}

pytestmark = pytest.mark.skipif(not RECORD.is_file(), reason="flight data absent")


def _data(path=RECORD, **options):
    return aeframe.get_datasource("flight-file", path=path,
                                  channels=EXAMPLES / "hfb320_channels.toml",
                                  aircraft=EXAMPLES / "hfb320.toml", trim="initial",
                                  band=(0.1, 8.0), **options).load()


def _model(dynamic_pressure="measured"):
    return aeframe.get_model("rigid", EXAMPLES / "hfb320.toml", rigid_body="longitudinal",
                             fixed=list(FIXED), values=FIXED, dynamic_pressure=dynamic_pressure)


def _book(name):
    ref, se = BOOK[name]
    return ref * NORM[name], se * NORM[name]


def _agrees(res):
    # against the book's white bounds with the estimator's white bound (the colour-corrected
    # std, the default on recorded data, is larger and would make the check looser)
    std = res.std_crb or res.std
    for n in BOOK:
        ref, se = _book(n)
        assert abs(res.estimates[n] - ref) < 2 * np.hypot(se, std[n]), \
            f"{n}: {res.estimates[n]:.4f} +- {std[n]:.4f} vs book {ref} +- {se}"
        assert std[n] < 0.1 * abs(ref), n
        assert res.std[n] >= 0.999 * std[n], n     # the correction never shrinks the bound


def test_record_reads_all_longitudinal_channels():
    data = _data()
    assert data.output_names == ["alpha", "q", "a_z", "V", "theta", "a_x", "q_dot"]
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
    six-output record and does not converge: see docs/time_domain.md). With the dynamic pressure
    held constant: measured, the filter's estimates move the same way as td-mle's, from about
    two s.e. on the other side of output error, to Cm_q -25.6 +- 0.7, Cm_delta -1.388 +- 0.018
    (docs/aircraft_file.md)."""
    res = aeframe.get_estimator("ekf", biases=True,
                                measurement_noise="estimate").fit(_model("constant"), _data())
    assert res.info["noise_estimation"]["method"] == "matching"
    _agrees(res)


def test_tdmle_longitudinal_matches_the_book_and_fdmle():
    """Time-domain output error (initial state and output biases estimated), dynamic pressure
    from the recorded speed, on the whole record: within 1.5 combined white-noise standard
    errors of the book (measured: Cm_alpha -0.7, Cm_q -1.3, Cm_delta -1.1; with the dynamic
    pressure constant -3.3, -1.9, -3.8), and in agreement with fd-mle on the same record within
    their combined colour-corrected s.e."""
    data = _data()
    td = aeframe.get_estimator("td-mle").fit(_model(), data)
    assert td.converged
    white = td.info["std_crb"]
    for n in BOOK:
        ref, se = _book(n)
        assert abs(td.estimates[n] - ref) < 1.5 * np.hypot(se, white[n]), \
            f"{n}: {td.estimates[n]:.4f} +- {white[n]:.4f} vs book {ref:.4f} +- {se}"
        assert white[n] < 1.2 * se, n           # the same information as the book's fit
        assert td.std[n] >= white[n], n          # the colour correction never shrinks it
    assert any("not white" in w for w in td.warnings)      # and it says its residuals are coloured
    const = aeframe.get_estimator("td-mle").fit(_model("constant"), data)
    for n in ("Cm_alpha", "Cm_delta"):     # the linearization's q̄ is the record's largest error
        ref, se = _book(n)
        assert abs(const.estimates[n] - ref) > 3 * np.hypot(se, const.info["std_crb"][n]), n
    fd = aeframe.get_estimator("fd-mle").fit(_model(), data)
    assert fd.covariance_kind == "coloured"                 # both report colour-corrected bounds
    for n in BOOK:
        assert abs(td.estimates[n] - fd.estimates[n]) < np.hypot(td.std[n], fd.std[n]), n


def test_tdmle_in_the_books_setup_reproduces_it():
    """td-mle set up as the book's fit is -- x0 fixed at the start of the record, no output
    biases, force and moment offsets (the book's C_D0, C_L0, C_m0) estimated, and the pitch rate's
    trim zero as steady flight has it (``trim_zero``: the first second's mean q, -0.0049 rad/s,
    is not a trim; subtracted, theta' = q would drift by 0.30 rad over the record) -- within one
    combined white standard error of the book on the three moment derivatives (measured:
    Cm_alpha -0.95, Cm_q +0.19, Cm_delta +0.82). The same set-up with the pitch rate's mean
    subtracted leaves q an offset no trimmed model has (fit 48 % instead of 76 %, the residual
    RMS doubled) and misses Cm_q and Cm_delta by 1.3 and 1.5."""
    model = aeframe.get_model("rigid", EXAMPLES / "hfb320.toml", rigid_body="longitudinal",
                              fixed=list(FIXED), values=FIXED, dynamic_pressure="measured",
                              biases=["Cz_0", "Cm_0", "Cx_0"])
    est = aeframe.get_estimator("td-mle", estimate_x0=False, estimate_bias=False)
    data = _data(trim_zero=["q", "q_dot"])
    assert data.metadata["trim"]["q"] == 0.0 and data.metadata["trim_zero"] == ["q", "q_dot"]
    res = est.fit(model, data)
    assert res.converged
    white = res.info["std_crb"]
    miss = {n: (res.estimates[n] - _book(n)[0]) / np.hypot(_book(n)[1], white[n]) for n in BOOK}
    assert all(abs(v) < 1.0 for v in miss.values()), miss
    subtracted = est.fit(model, _data())
    rms = {r: f.info["fit_metrics"]["q"]["rms"] for r, f in (("zero", res), ("mean", subtracted))}
    assert rms["mean"] > 1.8 * rms["zero"], rms
    w2 = subtracted.info["std_crb"]
    assert abs(subtracted.estimates["Cm_delta"] - _book("Cm_delta")[0]) > 1.2 * np.hypot(
        _book("Cm_delta")[1], w2["Cm_delta"]), subtracted.estimates["Cm_delta"]


@pytest.mark.slow
def test_independent_implementation_reproduces_the_book():
    """tests/hfb320_book.py, the book's nonlinear model fitted by scipy, gives the book's
    numbers (to a tenth of their standard errors): the reference is what the book says."""
    _, Z, U = book.load(RECORD)
    p, se = book.fit(Z, U)
    for n, k in (("Cm_alpha", "CMAL"), ("Cm_q", "CMQ"), ("Cm_delta", "CMDE")):
        i = book.NAMES.index(k)
        assert p[i] == pytest.approx(BOOK[n][0], abs=0.1 * BOOK[n][1]), n
        assert se[i] == pytest.approx(BOOK[n][1], rel=0.05), n


def test_dynamic_pressure_is_the_linear_models_bias(tmp_path, monkeypatch):
    """A noise-free record simulated by the book's nonlinear model (its published estimates,
    the recorded elevator and thrust; q made non-dimensional with the instantaneous speed, as
    aeframe does, instead of the book's constant V0): the linear model with the dynamic
    pressure constant misses the moment derivatives by 3-5 book standard errors (the
    linearization's neglected q̄ variation over 105-113 m/s), with it measured by less than
    half of one. (With the book's V0 normalization Cm_q differs by 0.9 s.e.: a difference of
    definition, the q term scaling with V^2 instead of V.)"""
    monkeypatch.setattr(book, "Q_NORM", None)
    raw = np.loadtxt(RECORD)
    _, _, U = book.load(RECORD)
    # (with q c/2V, Cm_q means the same in both models: no normalization factor)
    p = np.array([0.11778, -0.05177, 0.23495, -0.20450, 0.36341, 3.21170, 0.13439, -0.01390,
                  BOOK["Cm_alpha"][0], BOOK["Cm_q"][0], BOOK["Cm_delta"][0]])
    raw[:, [4, 5, 6, 7, 8, 9, 10]] = book.simulate(p, U)
    path = tmp_path / "hfb320_book_model.asc"
    np.savetxt(path, raw, fmt="%.10g")
    data = _data(path)
    truth = {"Cm_alpha": p[8], "Cm_q": p[9], "Cm_delta": p[10]}
    miss = {}
    for dp in ("constant", "measured"):
        res = aeframe.get_estimator("td-mle", covariance="white").fit(_model(dp), data)
        miss[dp] = {n: (res.estimates[n] - truth[n]) / _book(n)[1] for n in BOOK}
    assert all(abs(v) < 0.5 for v in miss["measured"].values()), miss
    assert abs(miss["constant"]["Cm_alpha"]) > 3 and abs(miss["constant"]["Cm_delta"]) > 3, miss


def test_tutorial_script_validates_the_fit(capsys):
    """examples/hfb320_longitudinal.py (docs/aircraft_file.md's tutorial), fd-mle only: the model
    flown through the recorded elevator reproduces the short-period channels."""
    mod = load_example("hfb320_longitudinal")
    res = mod.run(FLIGHT, ekf=False)
    val = res["validation"]
    # better than the trim (fit 0 %) on every channel that the 3-2-1-1 and the pulse drive
    for ch in ("alpha", "q", "a_z", "theta", "a_x"):
        assert val[ch]["fit %"] > 25 and val[ch]["theil"] < 0.35, ch
    assert "fd-mle model flown" in capsys.readouterr().out


def test_short_period_with_measured_dynamic_pressure_takes_v_from_the_record():
    """A constant-speed model can still follow the recorded dynamic pressure: the record's V
    feeds the products and is not an unmatched channel for any estimator."""
    data = _data()
    model = aeframe.get_model("rigid", EXAMPLES / "hfb320.toml", dynamic_pressure="measured",
                              fixed=list(FIXED), values=FIXED)
    assert "V" not in model.output_names
    short = data.select_outputs(["alpha", "q", "a_z", "V"])
    res = {name: aeframe.get_estimator(name, **opts).fit(model, short)
           for name, opts in (("td-mle", {}), ("fd-mle", {}),
                              ("ekf", {"measurement_noise": "estimate"}))}
    for r in res.values():
        assert set(r.info.get("output_names", ["alpha", "q", "a_z"])) <= {"alpha", "q", "a_z"}
        assert r.estimates["Cm_alpha"] < 0 and r.estimates["Cm_delta"] < 0
    td, fd = res["td-mle"], res["fd-mle"]
    for n in BOOK:
        assert abs(td.estimates[n] - fd.estimates[n]) < np.hypot(td.std[n], fd.std[n]), n
