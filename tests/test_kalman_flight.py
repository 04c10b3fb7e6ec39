"""ekf noise handling on the recorded HFB-320 flight test (skipped when the shared recordings are
absent). The issue's case: with process noise given and the measurement noise estimated, the q and
a_z noise estimates used to fall to ~1e-20 with a mean NIS below its band and no warning."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import aeframe
from conftest import FLIGHT, load_example

pytestmark = pytest.mark.skipif(not (FLIGHT / "hfb320_1_10.asc").is_file(),
                                reason="flight data absent")


@pytest.fixture(scope="module")
def example():
    return load_example("recorded_flight")


@pytest.fixture(scope="module")
def record(example):
    return example.load(FLIGHT)


def _fit(example, data, **settings):
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always", aeframe.EstimationWarning)
        r = aeframe.get_estimator("ekf", biases=True, measurement_noise="estimate",
                                  **settings).fit(example.model(), data)
    return r, [str(w.message) for w in rec]


@pytest.mark.parametrize("method", ["matching", "likelihood"])
def test_too_much_given_process_noise_no_longer_collapses_silently(example, record, method):
    """The issue's recipe with ten times the example's process noise: every estimated sensor
    noise stays at or above its floor (a tenth of the third-difference estimate of the record's
    white noise), an estimate on its floor is named in a warning, and the mean NIS outside its
    chi-square band is a warning too."""
    from aeframe_plugins.kalman import difference_noise_std

    r, caught = _fit(example, record, state_noise={"alpha": 1e-4, "q": 1e-3}, noise_method=method)
    sig = np.array(r.info["measurement_noise_std"])
    floor = 0.1 * difference_noise_std(record.outputs)
    np.testing.assert_allclose(r.info["measurement_noise_floor"], floor, rtol=1e-12)
    assert np.all(sig >= floor * (1 - 1e-12))
    lo, hi = r.info["nis_band_95"]
    assert not lo <= r.info["mean_nis"] <= hi
    assert any("chi-square band" in w for w in caught)
    at_floor = r.info["noise_estimation"]["at_floor"]
    assert at_floor and all(any(o in w and "floor" in w for w in caught) for o in at_floor)
    assert r.warnings == caught


@pytest.mark.slow
def test_process_noise_estimated_with_the_sensor_noise(example, record):
    """Filter-error estimation of both: the q and a_z sensor noise stay well above their floors,
    the process-noise intensities are positive, and the mean NIS lies inside its band."""
    r, caught = _fit(example, record, state_noise="estimate")
    sig = dict(zip(r.info["output_names"], r.info["measurement_noise_std"], strict=True))
    floor = dict(zip(r.info["output_names"], r.info["measurement_noise_floor"], strict=True))
    for o in ("q", "a_z"):
        assert sig[o] > 3 * floor[o], (o, sig[o], floor[o])
    assert all(v > 0 for v in r.info["process_noise"].values())
    lo, hi = r.info["nis_band_95"]
    assert lo <= r.info["mean_nis"] <= hi
    assert not any("chi-square band" in w for w in caught)
    for o in r.info["noise_estimation"]["at_floor"]:       # named, if any
        assert any(o in w and "floor" in w for w in caught)


def _alpha_advanced(data, seconds):
    y = data.outputs.copy()
    j = data.output_names.index("alpha")
    y[:, j] = np.interp(data.t + seconds, data.t, data.outputs[:, j])
    return aeframe.TimeSeriesData(data.t, data.inputs, y, data.input_names, data.output_names,
                                  metadata=dict(data.metadata))


@pytest.mark.slow
def test_estimated_process_noise_on_alpha_is_equation_error_and_says_so(example, record):
    """Why the filter-error fit gives Cm_q ~ -44 on the 0-25 s record (fd-mle -28): the likelihood
    puts the alpha sensor noise on its floor and explains alpha's innovations by process noise on
    alpha, so the filter resets alpha to every sample and the pitch equation is fitted with the
    measured alpha as an exact input (equation error). Then a time skew tau between alpha and q
    biases Cm_q by Cm_alpha * tau * 2V/c (alpha(t - tau) ~ alpha - tau q in q' = M_a alpha + M_q q):
    advancing alpha by 0.2 s moves Cm_q by that closed form within 25 %, whereas without process
    noise (output error) it moves by less than a fifth of it. The result names the regime."""
    ac = aeframe.load_aircraft(example.AIRCRAFT)
    two_v_over_c = 2.0 * ac.airspeed / ac.chord
    tau = 0.2
    est, caught = _fit(example, record, state_noise="estimate")
    assert est.info["noise_estimation"]["equation_error_states"] == ["alpha"]
    assert any("equation-error regime" in w for w in caught)
    shifted, _ = _fit(example, _alpha_advanced(record, tau), state_noise="estimate")
    expected = -est.estimates["Cm_alpha"] * tau * two_v_over_c       # Cm_q(advanced) - Cm_q
    moved = shifted.estimates["Cm_q"] - est.estimates["Cm_q"]
    assert moved == pytest.approx(expected, rel=0.25), (moved, expected)
    oe, _ = _fit(example, record, noise_method="matching")
    oe_shifted, _ = _fit(example, _alpha_advanced(record, tau), noise_method="matching")
    assert abs(oe_shifted.estimates["Cm_q"] - oe.estimates["Cm_q"]) < 0.2 * abs(expected)
    assert not oe.info["noise_estimation"].get("equation_error_states")
