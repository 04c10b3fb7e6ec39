"""Flexibility criterion: F against closed form, the rigid model's bias along a sweep, crossings.

Uses the conftest's made-up aircraft (numbers written in conftest, not the preliminary c2/c3).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import aeframe
from aeframe.core.errors import AircraftError, InputError
from aeframe.studies.criterion import (
    FIVE_PERCENT,
    TWO_SIGMA,
    crossing,
    default_scales,
    flexibility_criterion,
    flexibility_table,
)


def _F_closed_form(spec: dict, scale: float = 1.0) -> np.ndarray:
    """F_i = (2 M_i omega_i^2 / (rho u^2 S c) - C^eta_i_eta_i)^-1 from the raw numbers."""
    fl, geo = spec["flight"], spec["geometry"]
    qsc2 = fl["density"][0] * fl["airspeed"][0] ** 2 * geo["wing_area"][0] * geo["chord"][0]
    return np.array([1.0 / (2 * m["generalized_mass"][0] * (scale * m["omega"][0]) ** 2 / qsc2
                            - m["C_eta"][i]) for i, m in enumerate(spec["modes"])])


@pytest.mark.parametrize("scale", [1.0, 2.5, 0.6])
def test_F_per_mode_against_closed_form(tiny, tiny_spec, scale):
    ac = tiny.with_frequency_scale(scale)
    F = _F_closed_form(tiny_spec, scale)
    np.testing.assert_allclose(ac.flexibility_index(), F, rtol=1e-13)
    table = flexibility_table(ac)
    np.testing.assert_allclose([r["F"] for r in table], F, rtol=1e-13)
    np.testing.assert_allclose([r["omega"] for r in table],
                               [scale * m["omega"][0] for m in tiny_spec["modes"]], rtol=1e-14)
    assert [r["C_eta_ii"] for r in table] == [m["C_eta"][i] for i, m in
                                               enumerate(tiny_spec["modes"])]


def test_default_scales_stay_clear_of_divergence(tiny_spec, to_toml):
    tiny_spec["modes"][0]["C_eta"][0] = 2.0          # K_1 = 5 > 2: diverges below s = sqrt(2/5)
    ac = aeframe.parse_aircraft(to_toml(tiny_spec), source="div.toml")
    K = ac.stiffness_ratios()[0]
    s = default_scales(ac, margin=0.05)
    assert 1.0 in s and np.all(np.diff(s) < 0)
    assert K * s.min() ** 2 - 2.0 >= 0.05 * K - 1e-9        # kept clear of divergence
    assert s.min() < 1.2 * np.sqrt(2.05 / K ** 1) + 0.01     # ... but the sweep goes close
    F = ac.with_frequency_scale(s.min()).flexibility_index()
    assert np.all(F > 0) and F[0] <= 1 / (0.05 * K) + 1e-9


def test_crossing_interpolation_closed_form():
    F = np.array([0.1, 0.2, 0.4, 0.8])
    y = F**2                                           # 0.01, 0.04, 0.16, 0.64
    c = crossing(F, y, 0.25, scales=[4, 3, 2, 1])
    assert c.status == "crossed" and c.bracket == (2, 3)
    t = (0.25 - 0.16) / (0.64 - 0.16)
    assert c.F == pytest.approx(0.4 + t * 0.4, rel=1e-14)
    assert c.scale == pytest.approx(2 - t, rel=1e-14)
    assert crossing(F, y, 1.0).status == "not-reached" and crossing(F, y, 1.0).F is None
    below = crossing(F, y, 0.005)
    assert below.status == "below-range" and below.F == 0.1
    nan_first = crossing(F, np.array([np.nan, 0.04, 0.16, 0.64]), 0.1)
    assert nan_first.bracket == (1, 2)
    with pytest.raises(InputError, match="increasing"):
        crossing([0.2, 0.1], [0.0, 1.0], 0.5)


@pytest.fixture(scope="module")
def sweep():
    from conftest import aircraft_toml, one_mode_spec
    ac = aeframe.parse_aircraft(aircraft_toml(one_mode_spec()), source="tiny1.toml")
    return flexibility_criterion(ac, noise=0.01, replicates=3, scales=[5.0, 3.0, 1.8, 1.0, 0.7],
                                 data_options={"n_freq": 60, "omega_min": 0.5,
                                               "omega_max": 80.0})


def test_rigid_bias_grows_with_flexibility(sweep):
    assert np.all(np.diff(sweep.F) > 0) and sweep.n_ok.tolist() == [3] * 5
    worst = np.max([sweep.bias_over_sigma(n) for n in sweep.parameters], axis=0)
    assert np.all(np.diff(worst) > 0), worst
    # the derivative Eq. (4) shifts most at the flexible end: its bias grows monotonically too,
    # in the direction Eq. (4) predicts
    shift = {n: abs(sweep.eq4[n][-1] - sweep.true[n]) / abs(sweep.true[n]) for n in sweep.parameters}
    p = max(shift, key=shift.get)
    assert np.all(np.diff(np.abs(sweep.bias[p])) > 0)
    assert np.all(np.sign(sweep.bias[p]) == np.sign(sweep.eq4[p] - sweep.true[p]))
    assert sweep.F_aircraft == pytest.approx(sweep.F[sweep.own_index], rel=1e-14)


def test_crossings_are_consistent_with_the_sweep_points(sweep):
    F = sweep.F
    for thr, crossings, curve in ((TWO_SIGMA, sweep.crossings_2sigma, sweep.bias_over_sigma),
                                  (FIVE_PERCENT, sweep.crossings_5pct, sweep.rel_bias)):
        for n, c in crossings.items():
            y = curve(n)
            if c.status == "not-reached":
                assert np.all(y < thr) and c.F is None
            elif c.status == "below-range":
                assert y[0] >= thr and c.F == F[0]
            else:
                a, b = c.bracket
                assert b == a + 1 and np.all(y[: b] < thr) and y[b] >= thr
                assert F[a] <= c.F <= F[b]
                assert np.interp(c.F, F[a:b + 1], y[a:b + 1]) == pytest.approx(thr, rel=1e-12)
                assert sweep.scales[b] <= c.scale <= sweep.scales[a]
        first = min((c for c in crossings.values() if c.F is not None), key=lambda c: c.F,
                    default=None)
        overall = sweep.first_2sigma if thr == TWO_SIGMA else sweep.first_5pct
        if first is None:
            assert overall.status == "not-reached"
        else:
            assert overall.F == first.F
            assert crossings[overall.parameter].F == first.F
    verdict = sweep.verdict()
    i = sweep.own_index
    big = max(sweep.bias_over_sigma(n)[i] for n in sweep.parameters) > TWO_SIGMA
    five = max(sweep.rel_bias(n)[i] for n in sweep.parameters) > FIVE_PERCENT
    expect = {(False, False): "ADEQUATE", (True, True): "NOT ADEQUATE",
              (True, False): "BIASED BUT CLOSE", (False, True): "INCONCLUSIVE"}[(big, five)]
    assert f"is {expect}" in verdict


@pytest.mark.slow
def test_criterion_cli(tmp_path, tiny1_spec, to_toml, capsys):
    from aeframe.cli import main
    path = tmp_path / "tiny1.toml"
    path.write_text(to_toml(tiny1_spec), encoding="utf-8")
    out = tmp_path / "crit"
    assert main(["criterion", str(path), "--noise", "0.02", "--replicates", "2", "--scales", "3",
                 "0.7", "--n-freq", "40", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Flexibility criterion for aircraft tiny1" in text and "The rigid model" in text
    assert "<- this aircraft" in text
    d = json.loads((out / "criterion.json").read_text())
    assert d["scales"] == [3.0, 1.0, 0.7] and d["verdict"] in text
    assert (out / "criterion.png").stat().st_size > 1000


def test_criterion_input_errors(tiny1):
    with pytest.raises(InputError, match="--noise"):
        flexibility_criterion(tiny1, noise=-0.1)
    with pytest.raises(InputError, match="--replicates"):
        flexibility_criterion(tiny1, replicates=1)
    with pytest.raises(InputError, match="--scales"):
        flexibility_criterion(tiny1, scales=[2.0, 0.0])
    with pytest.raises(AircraftError, match="no elastic modes"):
        flexibility_criterion(tiny1.rigid_only())
