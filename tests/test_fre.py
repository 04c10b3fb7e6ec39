"""Frequency-response error (``fre``): estimated MIMO responses as data.

References: the python-control response of the flexwing matrices transcribed in
``test_multi_effector`` (exact data), fd-mle on the same simulated records (agreement), the
Monte-Carlo scatter over seeded records (bounds), and the Cauchy-Schwarz inequality (a weighted
fit's sandwich is at least the Cramér-Rao bound of the unweighted one).

The records: orthogonal multisines on the three effectors of ``flexwing``, two 30-s periods at
100 Hz in periodic steady state, harmonics 1-30 rad/s (short period and first bending), 1 deg
each, white sensor noise at amplitude SNR 20. At 100 Hz and 30 rad/s the sampled-data transform
of the records (feed-through outputs divided by the hold's transform, aliasing) is exact to
~0.5 % of a response with the continuous model; at 50 Hz and 60 rad/s 2 % on the wing-tip
accelerometers, which fre (weighting by the measured noise) turned into a bias of up to 3 std.
The model's exact sampled response (``sample_time``, ``aeframe.lti.held``) removes it (the
50-Hz test below; docs/multi_input.md section 4).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import aeframe
from aeframe.core.data import FrequencyResponseData
from aeframe.core.errors import DataError, InputError
from aeframe.signals.mimo import mimo_response
from aeframe.signals.oms import orthogonal_multisines
from aeframe.testing import check_estimator

EFFECTORS = ["bf", "wf_in", "wf_out"]
FS = 100.0


@pytest.fixture(scope="module")
def design():
    return orthogonal_multisines(EFFECTORS, 30.0, 1 / FS, 1.0, 30.0, amplitude_deg=1.0,
                                 periods=2, restarts=0)


def _record(design, seed: int, **options):
    return aeframe.get_datasource("simulated-time", aircraft="flexwing", sample_rate=FS,
                                  input=design.u, initial_state="periodic", noise_snr=20.0,
                                  seed=seed, **options).load()


def _fit(name: str, data, **settings):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return aeframe.get_estimator(name, **settings).fit(aeframe.get_model("full", "flexwing"),
                                                           data)


def test_check_estimator():
    check_estimator("fre")


def test_exact_response_recovers_the_truth():
    """python-control's MIMO response of the transcribed matrices, with a stated 1 % std: fre
    from 0.8 x the truth returns the truth to 1e-6."""
    from test_multi_effector import OMEGA, reference_system

    ct = pytest.importorskip("control")
    H = np.transpose(ct.frequency_response(reference_system("full"), OMEGA).frdata, (2, 0, 1))
    std = 0.01 * np.abs(H) + 1e-6
    data = FrequencyResponseData(OMEGA, H, ["alpha", "q", "a_z", "a_z@tip_fwd", "a_z@tip_aft"],
                                 EFFECTORS, noise_std=std, metadata={"source": "python-control"})
    ac = aeframe.load_aircraft("flexwing")
    truth = ac.derivatives
    start = {k: 0.8 * truth[k] for k in ac.rigid_derivative_names()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = aeframe.get_estimator("fre").fit(aeframe.get_model("full", "flexwing",
                                                                 values=start), data)
    assert res.converged and res.covariance_kind == "crb"
    for n in res.parameter_names:
        assert abs(res.estimates[n] - truth[n]) <= 1e-6 * abs(truth[n]), (n, res.estimates[n])
    # the points are used as given: 120 frequencies x 5 outputs x 3 inputs
    assert res.info["n_points"] == OMEGA.size * 15 and res.info["points"] == "grid"


def test_fre_agrees_with_fdmle_on_oms_records(design):
    """Three records (seeds 100-102): every fre estimate within 1.5 fd-mle std of fd-mle's and
    at least 90 % within 1 std (measured: 29/30 within 1, the largest 1.04); the same
    information, so std within 25 % of fd-mle's. fre fits each input at its own harmonics."""
    d = []
    for seed in (100, 101, 102):
        rec = _record(design, seed)
        fd, fre = _fit("fd-mle", rec), _fit("fre", rec)
        m = mimo_response(rec, "oms")
        n_own = sum(o["omega"].size for o in m.own)
        # own harmonics on the common grid (the end harmonics outside it are not fitted)
        assert n_own - 6 <= fre.info["n_points"] / 5 <= n_own and fre.info["points"] == "own"
        for n in fd.parameter_names:
            d.append((fre.estimates[n] - fd.estimates[n]) / fd.std[n])
            assert 0.75 < fre.std[n] / fd.std[n] < 1.25, (seed, n, fre.std[n], fd.std[n])
    d = np.abs(np.array(d))
    assert d.max() < 1.5 and np.mean(d < 1.0) >= 0.9, d


@pytest.mark.slow
def test_fre_bounds_match_the_monte_carlo_scatter(design):
    """20 records (seeds 100-119). Measured: fre's Monte-Carlo std / mean reported std 0.82-1.18
    per derivative (RMS over the ten 1.02), fd-mle's 0.94-1.24; 98 % of the fre estimates within
    1 fd-mle std of fd-mle's, the largest 1.27. The std of a 20-sample std is 16 %: per
    derivative the band is 0.55-1.5 (3 sigma), the RMS over ten 0.8-1.25; agreement: 90 %."""
    est, std, diff = [], [], []
    for seed in range(100, 120):
        rec = _record(design, seed)
        fd, fre = _fit("fd-mle", rec), _fit("fre", rec)
        names = fd.parameter_names
        est.append([fre.estimates[n] for n in names])
        std.append([fre.std[n] for n in names])
        diff.append([(fre.estimates[n] - fd.estimates[n]) / fd.std[n] for n in names])
    ratio = np.std(est, axis=0, ddof=1) / np.mean(std, axis=0)
    assert np.all((ratio > 0.55) & (ratio < 1.5)), dict(zip(names, ratio, strict=True))
    assert 0.8 < np.sqrt(np.mean(ratio**2)) < 1.25, ratio
    diff = np.abs(np.array(diff))
    assert np.mean(diff < 1.0) >= 0.9 and diff.max() < 2.0, diff.max(axis=0)


def test_own_points_versus_the_interpolated_grid(design):
    """Fitting the interpolated grid as well counts each input's information about m times (each
    interpolated point is a combination of two own ones): its bounds are optimistic by about
    sqrt(m) = 1.7; fitting the own harmonics only is the default."""
    rec = _record(design, 100)
    own, grid = _fit("fre", rec), _fit("fre", rec, points="grid")
    ratio = np.array([own.std[n] / grid.std[n] for n in own.parameter_names])
    assert np.all(ratio > 1.3), ratio
    assert grid.info["n_points"] > 2.5 * own.info["n_points"]


def test_coherence_weighting_sandwich_is_at_least_the_ml_bound(design):
    """Tischler's coherence weights: the covariance is the sandwich with the reported variances,
    which by Cauchy-Schwarz is at least the bound of the unweighted fit (kept as std_crb), and
    equals a plain-numpy transcription of (S'WS)^-1 S'W V W S (S'WS)^-1."""
    rec = _record(design, 101)
    res = _fit("fre", rec, weighting="coherence")
    assert res.covariance_kind == "sandwich" and res.std_crb is not None
    for n in res.parameter_names:
        if np.isfinite(res.std[n]):
            assert res.std[n] >= res.std_crb[n] * (1 - 1e-9), n
    # independent transcription of the estimate's covariance at the returned estimate
    m = mimo_response(rec, "oms", n_noise=24)
    own = np.stack([np.isclose(m.omega[:, None], o["omega"][None]).any(axis=1) for o in m.own],
                   axis=1)[:, None, :]
    c = own * (1.58 * (1 - np.exp(-np.clip(m.coherence, 0, 1)))) ** 2
    model = aeframe.get_model("full", "flexwing")
    ok = [i for i, n in enumerate(res.parameter_names) if res.identifiable[n]]
    # the record's transforms: the held input's factor on the feed-through (sample_time)
    _, dH = model.sensitivities(m.omega, np.asarray(res.theta),
                                sample_time=m.metadata["sample_time"])
    out = [model.output_names.index(o) for o in m.output_names]
    S = dH[:, out][..., ok].reshape(-1, len(ok))
    V = np.maximum(m.std, 1e-12 * np.abs(m.response).max()).reshape(-1) ** 2
    W = c.reshape(-1) * np.ones(m.std.shape).reshape(-1) / V
    A = 2 * np.real(S.conj().T @ (W[:, None] * S))
    B = 2 * np.real(S.conj().T @ ((W**2 * V)[:, None] * S))
    Ai = np.linalg.inv(A)
    ref = np.sqrt(np.diag(Ai @ B @ Ai))
    got = np.array([res.std[res.parameter_names[i]] for i in ok])
    np.testing.assert_allclose(got, ref, rtol=1e-6)


def test_frequency_file_round_trip(design, tmp_path):
    """Responses written to a frequency file and read back fit like the MimoResponse itself (the
    file holds the common grid: every point is fitted; it holds each point's std but not the
    errors' covariance across outputs, so the file fits independent points and so must the
    MimoResponse to compare)."""
    from aeframe_plugins.datasources import write_frequency_file

    m = mimo_response(_record(design, 102), "oms", n_noise=24)
    path = write_frequency_file(m.to_frequency_data(), tmp_path / "mimo.csv")
    back = aeframe.get_datasource("frequency-file", path=path).load()
    a, b = _fit("fre", m, points="grid", noise_correlation="none"), _fit("fre", back)
    assert b.info["noise_correlation"] == "none"
    with pytest.raises(InputError, match="noise_correlation='full'"):
        _fit("fre", back, noise_correlation="full")
    for n in a.parameter_names:
        if np.isfinite(a.std[n]):
            assert abs(a.estimates[n] - b.estimates[n]) < 1e-6 * a.std[n], n
            assert b.std[n] == pytest.approx(a.std[n], rel=1e-6)


def test_bad_input_is_named(design):
    rec = _record(design, 100)
    m = mimo_response(rec, "oms")
    bare = FrequencyResponseData(m.omega, m.response, m.output_names, m.input_names)
    with pytest.raises(DataError, match="no uncertainty") as e:
        _fit("fre", bare)
    assert e.value.field == "noise_std"
    with pytest.raises(InputError, match="points='own'"):
        _fit("fre", m.to_frequency_data(), points="own")
    with pytest.raises(DataError, match="coherence"):
        _fit("fre", FrequencyResponseData(m.omega, m.response, m.output_names, m.input_names,
                                          noise_std=m.std), weighting="coherence")
    for bad in ({"points": "all"}, {"covariance": "coloured"}, {"n_noise": 1},
                {"weighting": "cifer"}, {"tol": -1.0}):
        with pytest.raises(InputError):
            _fit("fre", m, **bad)
    # the same signal on two effectors: the responses cannot be separated, named
    u = design.u.copy()
    u[:, 1] = u[:, 0]
    same = aeframe.get_datasource("simulated-time", aircraft="flexwing", sample_rate=FS,
                                  input=u, initial_state="periodic", noise_snr=20.0,
                                  seed=1).load()
    with pytest.raises(DataError, match="collinear"):
        _fit("fre", same)


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_frequency_file_keeps_how_the_record_was_transformed(tmp_path, suffix):
    """sample_time and input_hold (the model's response depends on them) survive the file, in
    the one-input and the several-input layouts; a file without them reads as before."""
    from aeframe_plugins.datasources import read_frequency_file, write_frequency_file

    w = np.array([1.0, 2.0, 3.0])
    for ins in (["delta"], ["delta", "flap"]):
        H = np.ones((3, 2, len(ins)), complex) * (1 + 2j)
        d = FrequencyResponseData(w, H, ["alpha", "q"], ins,
                                  metadata={"sample_time": 0.02, "input_hold": "zoh-mid"})
        back = read_frequency_file(write_frequency_file(d, tmp_path / f"r{len(ins)}{suffix}"))
        assert back.metadata["sample_time"] == 0.02 and back.metadata["input_hold"] == "zoh-mid"
        np.testing.assert_array_equal(back.response, H)
        bare = read_frequency_file(write_frequency_file(
            FrequencyResponseData(w, H, ["alpha", "q"], ins), tmp_path / f"b{len(ins)}{suffix}"))
        assert "sample_time" not in bare.metadata and "input_hold" not in bare.metadata


@pytest.mark.slow
def test_fre_is_unbiased_at_50_hz_up_to_60_rad_s():
    """The wing-tip accelerometers at 50 Hz, OMS harmonics 1-60 rad/s (omega dt up to 1.2): the
    same record at SNR 20 and SNR 2000 (the same noise, 100 x smaller) gives the same errors in
    units of each fit's std when the fit is unbiased; a bias b shows up 100 x larger at SNR 2000.
    Measured: equal to 0.005 std, i.e. |bias| < 1e-4 std at SNR 20. With the continuous model and
    the feed-through's sinc alone (before) the errors at SNR 2000 were up to 280 std (Cm_bf; the
    Cm derivatives 195-265 std on average over seeds 100-102): a bias of 2-2.7 std at SNR 20."""
    d = orthogonal_multisines(EFFECTORS, 30.0, 1 / 50.0, 1.0, 60.0, amplitude_deg=1.0,
                              periods=2, restarts=0)
    z = []
    for snr in (20.0, 2000.0):
        rec = aeframe.get_datasource("simulated-time", aircraft="flexwing", sample_rate=50.0,
                                     input=d.u, initial_state="periodic", noise_snr=snr,
                                     seed=100).load()
        assert {"a_z@tip_fwd", "a_z@tip_aft"} <= set(rec.output_names)
        truth = rec.metadata["true_values"]
        res = _fit("fre", rec)
        z.append(np.array([(res.estimates[p] - truth[p]) / res.std[p]
                           for p in res.parameter_names]))
    np.testing.assert_allclose(z[1], z[0], atol=0.05)
