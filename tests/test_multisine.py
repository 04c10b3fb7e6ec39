"""Orthogonal phase-optimized multisines (aeframe.signals.oms).

Orthogonality and cross-spectra are checked with plain numpy (inner products, ``numpy.fft``),
the peak factor with its definition, the input file by reading it back with ``csv``.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

import aeframe
from aeframe.core.errors import InputError
from aeframe.signals import design_input
from aeframe.signals.oms import (
    orthogonal_multisines,
    relative_peak_factor,
    schroeder_phases,
    write_input_file,
)


def _design(m, per_input, dt=0.02, T=40.0, **kw):
    """``per_input`` harmonics for each of ``m`` inputs from the second harmonic up."""
    w0 = 2 * np.pi / T
    return orthogonal_multisines(m, T, dt, 1.5 * w0, (m * per_input + 1.5) * w0, **kw)


def _rpf(u):
    return (u.max(axis=0) - u.min(axis=0)) / (2 * np.sqrt(2) * np.sqrt(np.mean(u**2, axis=0)))


@pytest.fixture(scope="module")
def four():
    return _design(4, 15, amplitude_deg=[2.0, 3.0, 1.0, 4.0], restarts=3)


def test_rpf_two_inputs_ten_harmonics():
    d = _design(2, 10, restarts=3)
    assert [k.size for k in d.harmonics] == [10, 10]
    np.testing.assert_allclose(d.rpf, _rpf(d.u), rtol=1e-12)        # the definition
    assert np.all(d.rpf <= 1.1), d.rpf
    assert np.all(d.rpf < d.rpf_schroeder)


def test_rpf_four_inputs_fifteen_harmonics(four):
    assert [k.size for k in four.harmonics] == [15] * 4
    assert np.all(_rpf(four.u) <= 1.1), _rpf(four.u)


def _cross_spectra_vanish(d):
    """Every other input is zero at input i's harmonics (so is the cross-spectrum), plain FFT."""
    U = np.fft.rfft(d.u, axis=0)
    for i, ki in enumerate(d.harmonics):
        others = [j for j in range(d.n_inputs) if j != i]
        cross = np.conj(U[ki, i])[:, None] * U[np.ix_(ki, others)]
        assert np.max(np.abs(cross)) < 1e-10 * np.max(np.abs(U[ki, i])) ** 2


@pytest.mark.parametrize("m", [3, 4])
def test_rpf_ten_harmonics_with_power_tolerance(m):
    """3 and 4 interleaved inputs x 10 harmonics: RPF <= 1.1 once each harmonic's power may move
    by 20 % (flat, the best of an extensive search is 1.1296 / 1.1301 for 3 inputs and 1.1036 /
    1.1198 for 4: SEARCH_BEST, docs/multi_input.md)."""
    d = _design(m, 10, power_tolerance=0.2)
    assert [k.size for k in d.harmonics] == [10] * m
    assert np.all(_rpf(d.u) <= 1.1), _rpf(d.u)
    U = np.abs(np.fft.rfft(d.u, axis=0))
    for j, k in enumerate(d.harmonics):
        p = U[k, j] ** 2
        p = p / p.mean()                                     # relative to the flat spectrum
        assert np.all((p > 0.8 - 1e-9) & (p < 1.2 + 1e-9)), p
        np.testing.assert_allclose(U[k, j] * 2 / d.u.shape[0], d.amplitudes[j], rtol=1e-9)
    _cross_spectra_vanish(d)


# the lowest sampled RPF per input of an extensive search (flat spectrum, n = 2000): 300-400
# random starts, each clipping + L_p (p = 8...512) + an SLSQP minimax of the sampled
# peak-to-peak, plus 60 direct minimax starts and 150 basin-hopping steps (docs/multi_input.md)
SEARCH_BEST = {3: [1.1296, 0.9736, 1.1301], 4: [0.9651, 1.1036, 0.9732, 1.1198]}


@pytest.mark.parametrize("m", [3, 4])
def test_flat_ten_harmonics_reach_the_global_search(m):
    """Flat, 10 harmonics each: the default design (4 starts) comes within 1 % of the global
    search's best on the inputs whose harmonics are offset (k = 3i+1, 3i+2, 4i+1, 4i+3), which
    stay above 1.1: the done-when RPF <= 1.1 needs power_tolerance (above)."""
    d = _design(m, 10)
    r = _rpf(d.u)
    hard = [j for j, b in enumerate(SEARCH_BEST[m]) if b > 1.1]
    assert np.all(r[hard] <= 1.01 * np.array(SEARCH_BEST[m])[hard]), r
    assert np.all(r <= 1.14), r
    _cross_spectra_vanish(d)


def test_minimax_polish_is_a_local_minimum_of_the_sampled_peak_to_peak():
    """From an L_p-polished start, the minimax polish lowers the sampled RPF, and no small phase
    change lowers it further (the first-order optimality of a minimax point, checked with
    plain numpy on 300 random directions)."""
    from aeframe.signals.peak_factor import _lp_polish, _minimax_polish

    n, k = 2000, np.arange(4, 32, 3)
    a = np.ones(k.size)
    t = np.arange(n) / n

    def rpf(phi):
        u = np.cos(2 * np.pi * np.outer(t, k) + phi) @ a
        return (u.max() - u.min()) / (2 * np.sqrt(2) * np.sqrt(np.mean(u**2)))

    rng = np.random.default_rng(3)
    phi0 = _lp_polish(n, k, np.zeros(k.size, int), a, rng.uniform(-np.pi, np.pi, k.size), 1,
                      (8, 32, 128, 512))
    phi, amp = _minimax_polish(n, k, a, phi0)
    np.testing.assert_array_equal(amp, a)                    # no power tolerance: flat kept
    assert rpf(phi) < rpf(phi0) - 1e-4
    worse = [rpf(phi + 1e-4 * d / np.linalg.norm(d)) - rpf(phi)
             for d in rng.standard_normal((300, k.size))]
    assert min(worse) > -1e-7, min(worse)


def test_power_tolerance_is_checked():
    with pytest.raises(InputError) as exc:
        _design(2, 10, power_tolerance=1.5, restarts=0)
    assert exc.value.field == "power_tolerance"


@pytest.mark.slow
def test_rpf_three_inputs():
    """Three inputs: each input's harmonics 3 apart. Inputs whose harmonics are not multiples
    of 3 reach RPF 1.12-1.14 with 10-18 harmonics (many restarts: the optimum of their phase
    problem); 25 harmonics each reach <= 1.1."""
    d = _design(3, 25, restarts=8)
    assert [k.size for k in d.harmonics] == [25] * 3
    assert np.all(_rpf(d.u) <= 1.1), _rpf(d.u)


def test_inputs_are_orthogonal_and_cross_spectra_vanish(four):
    u = four.u
    G = u.T @ u
    scale = np.sqrt(np.outer(np.diag(G), np.diag(G)))
    off = np.abs(G - np.diag(np.diag(G))) / scale
    assert off.max() < 1e-10, off.max()
    U = np.fft.rfft(u, axis=0)
    n = u.shape[0]
    for i, ki in enumerate(four.harmonics):
        assert np.all(np.abs(U[ki, i]) > 1e-3 * np.abs(U[:, i]).max())
        others = [j for j in range(4) if j != i]
        # every other input is zero at input i's harmonics, so is the cross-spectrum
        assert np.max(np.abs(U[np.ix_(ki, others)])) < 1e-10 * np.abs(U[:, others]).max()
        cross = np.conj(U[ki, i])[:, None] * U[np.ix_(ki, others)]
        assert np.max(np.abs(cross)) < 1e-10 * np.max(np.abs(U[ki, i])) ** 2
        # and input i lives only on its harmonics (plus nothing at DC)
        rest = np.setdiff1d(np.arange(U.shape[0]), ki)
        assert np.max(np.abs(U[rest, i])) < 1e-10 * np.abs(U[:, i]).max()
    assert n == int(round(four.period / four.dt))


def test_harmonics_disjoint_interleaved_and_scaled(four):
    allk = np.concatenate(four.harmonics)
    assert np.unique(allk).size == allk.size                               # disjoint
    np.testing.assert_array_equal(np.sort(allk), np.arange(2, 62))          # the band, dealt out
    np.testing.assert_array_equal(four.harmonics[1], np.arange(3, 62, 4))
    np.testing.assert_allclose(np.max(np.abs(four.u), axis=0), np.deg2rad([2.0, 3.0, 1.0, 4.0]),
                               rtol=1e-12)
    for w, k in zip(four.frequencies, four.harmonics, strict=True):
        np.testing.assert_allclose(w, 2 * np.pi * k / four.period)


def test_zero_start_and_end(four):
    assert np.max(np.abs(four.u[0]) / four.limits) < 1e-9
    # the last sample is u(T - dt) ~ -u'(0) dt: the flattest zero crossing of a 9.7 rad/s band
    # at dt = 0.02 s leaves 3-7 % of the peak there
    assert np.all(four.end_values / four.limits <= 0.1), four.end_values / four.limits
    np.testing.assert_allclose(four.end_values,
                               np.maximum(np.abs(four.u[0]), np.abs(four.u[-1])))
    # the shift moves the waveform, it does not change the harmonics' amplitudes
    U = np.abs(np.fft.rfft(four.u, axis=0)) * 2 / four.u.shape[0]
    for j, (k, a) in enumerate(zip(four.harmonics, four.amplitudes, strict=True)):
        np.testing.assert_allclose(U[k, j], a, rtol=1e-9)
        assert np.ptp(a) < 1e-12 * a.max()                                  # flat power


def test_power_spectrum_per_input_and_periods():
    d = orthogonal_multisines(["a", "b"], 20.0, 0.02, 0.4, 10.0, restarts=0,
                              power=[lambda w: 1.0 / w**2, np.ones_like],
                              periods=2)
    U = np.abs(np.fft.rfft(d.u[: d.u.shape[0] // 2], axis=0))
    k = d.harmonics[0]
    # amplitude ~ sqrt(power) = 1/w
    np.testing.assert_allclose(U[k, 0] / U[k[0], 0], d.frequencies[0][0] / d.frequencies[0],
                               rtol=1e-9)
    np.testing.assert_allclose(d.u[: d.u.shape[0] // 2], d.u[d.u.shape[0] // 2:])
    assert d.time.size == d.u.shape[0] and d.periods == 2


def test_schroeder_phases_closed_form_and_seed():
    K = 12
    k = np.arange(1, K + 1)
    np.testing.assert_allclose(np.mod(schroeder_phases(np.ones(K)) + np.pi * k * (k - 1) / K
                                      + 1e-9, 2 * np.pi), 1e-9, atol=1e-9)
    a = _design(2, 10, restarts=1, seed=5)
    b = _design(2, 10, restarts=1, seed=5)
    np.testing.assert_array_equal(a.u, b.u)
    assert relative_peak_factor(np.cos(2 * np.pi * np.arange(400) / 400)) == pytest.approx(1.0)


@pytest.mark.parametrize(("kw", "field", "fix"), [
    ({"harmonics": [[2, 4, 6], [3, 4, 7]]}, "harmonics", "disjoint"),
    ({"omega_min": 1.0, "omega_max": 200.0}, "omega_max", "lower omega_max"),
    ({"omega_min": 0.1, "omega_max": 10.0}, "duration", "lengthen the record"),
    ({"omega_min": 1.0, "omega_max": 10.0, "amplitude_deg": [2.0, 0.0]}, "amplitude_deg",
     "positive amplitude"),
    ({"harmonics": [[2, 4], [3, 600]]}, "harmonics[1]", "below N/2"),
    ({"omega_min": 1.0, "omega_max": 1.2}, "duration", "fewer inputs"),
])
def test_bad_designs_are_named_errors(kw, field, fix):
    args = {"omega_min": None, "omega_max": None} | kw
    with pytest.raises(InputError) as exc:
        orthogonal_multisines(["a", "b"], 20.0, 0.02, args.pop("omega_min"),
                              args.pop("omega_max"), restarts=0, iterations=2, **args)
    assert exc.value.field == field
    assert fix in exc.value.fix
    if field == "harmonics":
        assert "[4]" in str(exc.value)


def test_input_file_round_trip(four, tmp_path):
    path = write_input_file(four, tmp_path / "oms.csv")
    with path.open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["time", "u1", "u2", "u3", "u4"]
    table = np.array(rows[1:], dtype=float)
    np.testing.assert_array_equal(table[:, 0], four.time)
    np.testing.assert_array_equal(table[:, 1:], four.u)                   # rad, full precision
    assert sorted(p.name for p in tmp_path.iterdir()) == ["oms.csv"]      # no temporary left
    d = orthogonal_multisines(["flap_in", "flap_out"], 10.0, 0.05, 1.0, 10.0, restarts=0)
    with d.write_csv(tmp_path / "named.csv").open() as fh:
        assert next(csv.reader(fh)) == ["time", "flap_in", "flap_out"]


def test_oms_input_kind_in_design_input_and_simulated_time():
    u, parts = design_input([{"kind": "oms", "inputs": 2, "omega_min": 1.0, "omega_max": 10.0,
                              "duration": 10.0, "amplitude": 0.02, "restarts": 0, "delay": 1.0},
                             {"kind": "oms", "inputs": 2, "omega_min": 1.0, "omega_max": 10.0,
                              "duration": 10.0, "amplitude": [0.01, 0.03], "restarts": 0,
                              "rest": 2.0}], 0.02)
    assert u.shape == (50 + 500 + 500 + 100, 2)
    np.testing.assert_allclose(np.max(np.abs(u[550:1050]), axis=0), [0.01, 0.03])
    assert parts[0]["names"] == ["u1", "u2"] and len(parts[0]["rpf"]) == 2
    assert parts[0]["start"] == 50 and parts[1]["stop"] == 1050
    with pytest.raises(InputError, match="same number of inputs"):
        design_input([{"kind": "doublet"}, {"kind": "oms", "inputs": 2, "restarts": 0}], 0.02)
    data = aeframe.get_datasource("simulated-time", aircraft="c2", input={
        "kind": "oms", "omega_min": 0.5, "omega_max": 20.0, "duration": 20.0,
        "amplitude": 0.02, "restarts": 0}).load()
    assert data.inputs.shape == (2000, 1)
    assert data.metadata["band"][0] == pytest.approx(2 * 2 * np.pi / 20.0)     # k = 2: 0.63 >= 0.5
    with pytest.raises(InputError, match="one effector"):
        aeframe.get_datasource("simulated-time", aircraft="c2", input={
            "kind": "oms", "inputs": 2, "restarts": 0}).load()


@pytest.mark.parametrize(("inputs", "kw", "field"), [
    (0, {}, "inputs"),
    (["a", "a"], {}, "inputs"),
    (True, {}, "inputs"),
    (["a", "b"], {"amplitude_deg": {"a": 1.0}}, "amplitude_deg"),
    (["a", "b"], {"amplitude_deg": "big"}, "amplitude_deg"),
    (["a", "b"], {"periods": 0}, "periods"),
    (["a", "b"], {"noise_every": 1}, "noise_every"),
    (["a", "b"], {"power": [np.ones_like]}, "power"),
    (["a", "b"], {"power": [np.ones_like, lambda w: -w]}, "power[1]"),
    (["a", "b"], {"harmonics": {"a": [2, 4]}}, "harmonics"),
    (["a", "b"], {"harmonics": [[2, 4]]}, "harmonics"),
    (["a", "b"], {"harmonics": [[2, 2.5], [3]]}, "harmonics[0]"),
    (["a", "b"], {"harmonics": [[2, 2], [3]]}, "harmonics[0]"),
])
def test_bad_arguments_name_the_field(inputs, kw, field):
    band = {} if "harmonics" in kw else {"omega_min": 1.0, "omega_max": 10.0}
    with pytest.raises(InputError) as exc:
        orthogonal_multisines(inputs, 20.0, 0.02, restarts=0, iterations=2, **band, **kw)
    assert exc.value.field == field and exc.value.fix


def test_noise_every_leaves_noise_harmonics_for_a_one_period_record():
    from aeframe.signals.mimo import oms_response

    d = orthogonal_multisines(["a", "b"], 20.0, 0.02, 0.35, 12.0, noise_every=4, restarts=0,
                              iterations=5)
    allk = np.concatenate(d.harmonics)
    free = np.setdiff1d(np.arange(allk.min(), allk.max() + 1), allk)
    np.testing.assert_array_equal(free, np.arange(allk.min() + 3, allk.max(), 4))
    y = np.column_stack([d.u[:, 0] + 0.5 * d.u[:, 1], d.u[:, 1]])     # a static 2 x 2 system
    res = oms_response(d.u, y, 0.02, d)
    H = np.broadcast_to(np.array([[1.0, 0.5], [0.0, 1.0]]), res.response.shape)
    np.testing.assert_allclose(res.response, H, atol=1e-9)
