"""fre under turbulence: the response errors' covariance across outputs and the block GLS fit.

References: the plain-numpy sample covariance of the errors of responses estimated from records
whose noise is known (a static system, so the truth is exact), a plain-numpy transcription of the
documented shrinkage, a dense weighted least squares (``scipy.linalg.block_diag`` of the block
covariances, Gauss-Newton on the stacked residuals), and the Monte-Carlo scatter of fre's
estimates over seeded flexwing records with Dryden turbulence (slow).

The records of the slow test are those of the measurement in docs/multi_input.md Sec. 4 and of
``examples/flexwing_mimo.py``: orthogonal multisines on the three flexwing effectors, two 30-s
periods at 100 Hz in periodic steady state, 1-30 rad/s, 1 deg, sensor noise at amplitude SNR 20,
Dryden turbulence of length 100 m.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg

import aeframe
from aeframe.core.errors import InputError
from aeframe.signals.mimo import mimo_response, oms_response, spectral_response
from aeframe.signals.mimo_noise import shrink_to_diagonal
from aeframe.signals.oms import orthogonal_multisines

EFFECTORS = ["bf", "wf_in", "wf_out"]
FS = 100.0
# a static 3-input, 3-output system y = D u + A n: the response is D at every frequency and the
# errors of the estimates are the noise alone, with covariance across outputs A A^T (scaled)
D = np.array([[1.0, -0.5, 0.2], [0.3, 0.8, -0.4], [-0.7, 0.1, 0.9]])
A = 0.05 * np.array([[1.0, 0.0, 0.0], [0.8, 0.6, 0.0], [-0.5, 0.3, 0.8]])


def _static_record(u: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``D u`` plus noise correlated across outputs, with a one-sample delay between outputs 1
    and 2 so that the cross-spectra are complex (the convention E[e e^H], not its conjugate)."""
    w = rng.standard_normal((u.shape[0], 3))
    n = w @ A.T
    n[:, 1] += 0.04 * np.roll(w[:, 0], 1)
    return u @ D.T + n


def _sample_covariance(err: np.ndarray) -> np.ndarray:
    """``E[e e^H]`` of errors ``(replicates, blocks, p)``, summed over the blocks."""
    return np.einsum("rbp,rbq->pq", err, err.conj()) / err.shape[0]


@pytest.mark.parametrize("method", ["oms", "spectral"])
def test_covariance_across_outputs_is_the_errors_sample_covariance(method):
    """40 records of the static system: the reported covariance of each (frequency, input) block,
    averaged over the records, equals the numpy sample covariance of the errors Ĥ - D across the
    records (summed over the blocks) within 8 % of the largest variance, its complex part (a
    delayed noise copy) included; its diagonal is the reported std**2 (to rounding)."""
    rng = np.random.default_rng(7)
    dt = 0.05
    if method == "oms":
        u = orthogonal_multisines(3, 20.0, dt, 0.5, 12.0, periods=2, restarts=0).u
    else:
        u = rng.standard_normal((1600, 3))
    errs, reps = [], []
    for _ in range(40):
        if method == "spectral":
            u = rng.standard_normal((1600, 3))
        y = _static_record(u, rng)
        m = (oms_response(u, y, dt, n_noise=24) if method == "oms"
             else spectral_response(u, y, dt, nperseg=128))
        assert m.covariance is not None and m.covariance.shape == (m.omega.size, 3, 3, 3)
        np.testing.assert_allclose(np.real(np.diagonal(m.covariance, axis1=2, axis2=3)),
                                   np.transpose(m.std, (0, 2, 1)) ** 2, rtol=1e-14, atol=0)
        np.testing.assert_allclose(m.covariance, np.conj(np.swapaxes(m.covariance, 2, 3)),
                                   atol=1e-15 * np.max(m.std) ** 2)
        if method == "oms":     # the own harmonics: measured, not interpolated
            for j, o in enumerate(m.own):
                errs.append(o["response"] - D[None, :, j])
                reps.append(o["covariance"])
        else:
            errs.append(np.transpose(m.response - D[None], (0, 2, 1)).reshape(-1, 3))
            reps.append(m.covariance.reshape(-1, 3, 3))
    if method == "oms":     # regroup by input: the replicates hold the same blocks
        n_in = 3
        errs = [np.concatenate(errs[r * n_in:(r + 1) * n_in]) for r in range(40)]
        reps = [np.concatenate(reps[r * n_in:(r + 1) * n_in]) for r in range(40)]
    emp = _sample_covariance(np.array(errs))
    rep = np.mean(np.array(reps), axis=0).sum(axis=0)
    scale = np.max(np.real(np.diag(emp)))
    np.testing.assert_allclose(rep, emp, atol=0.08 * scale)
    # E[e1 conj(e2)] of the delayed copy: positive imaginary part (0.04 * 0.05 sin(w dt))
    assert np.imag(rep[0, 1]) > 0.05 * scale and np.imag(emp[0, 1]) > 0.05 * scale
    # strongly correlated (about 0.9 at low frequency), not independent points
    assert np.abs(rep[0, 1]) > 0.5 * np.sqrt(np.real(rep[0, 0] * rep[1, 1]))


def _shrink_reference(C: np.ndarray, n: float) -> np.ndarray:
    """Plain transcription of the documented rule, one block at a time."""
    out = np.empty_like(C)
    for b in np.ndindex(C.shape[:-2]):
        c = C[b]
        s = np.sqrt(np.real(np.diag(c)))
        r = c / np.outer(s, s)
        num = den = 0.0
        for i in range(c.shape[0]):
            for j in range(c.shape[0]):
                if i != j:
                    num += (1 - abs(r[i, j]) ** 2) ** 2 / n
                    den += abs(r[i, j]) ** 2
        lam = min(1.0, num / den)
        out[b] = (1 - lam) * c + lam * np.diag(np.diag(c))
    return out


def test_shrinkage_keeps_the_diagonal_and_makes_few_samples_invertible():
    rng = np.random.default_rng(3)
    # 3 samples of 5 correlated outputs: rank 3, singular; and 200 samples: nearly unshrunk
    mix = rng.standard_normal((5, 5)) + 1j * rng.standard_normal((5, 5))
    for n in (3, 200):
        X = (rng.standard_normal((4, n, 5)) + 1j * rng.standard_normal((4, n, 5))) @ mix.T
        C = np.einsum("bnp,bnq->bpq", X, X.conj()) / n
        Cs, lam = shrink_to_diagonal(C, n)
        np.testing.assert_allclose(Cs, _shrink_reference(C, n), rtol=1e-12)
        np.testing.assert_array_equal(np.diagonal(Cs, axis1=1, axis2=2),
                                      np.diagonal(C, axis1=1, axis2=2))
        assert np.all(np.linalg.eigvalsh(Cs) > 0)
        assert np.all(lam < 0.05) if n == 200 else np.all(lam > 0.05)
    # independent outputs: the spurious correlations of 24 samples are mostly shrunk away
    X = rng.standard_normal((200, 24, 5)) + 1j * rng.standard_normal((200, 24, 5))
    lam = shrink_to_diagonal(np.einsum("bnp,bnq->bpq", X, X.conj()) / 24, 24)[1]
    assert np.median(lam) > 0.9
    with pytest.raises(InputError):
        shrink_to_diagonal(np.ones((3, 2)), 4)


@pytest.fixture(scope="module")
def design():
    return orthogonal_multisines(EFFECTORS, 30.0, 1 / FS, 1.0, 30.0, amplitude_deg=1.0,
                                 periods=2, restarts=0)


def _record(design, seed: int, sigma: float):
    return aeframe.get_datasource(
        "simulated-time", aircraft="flexwing", sample_rate=FS, input=design.u,
        initial_state="periodic", noise_snr=20.0, seed=seed,
        turbulence={"sigma": sigma, "length": 100.0} if sigma > 0 else None).load()


def _fit(name: str, data, **settings):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return aeframe.get_estimator(name, **settings).fit(aeframe.get_model("full", "flexwing"),
                                                           data)


def test_gls_fit_is_the_dense_weighted_least_squares(design):
    """A turbulent record (sigma 0.3 m/s): fre's block GLS estimate and covariance equal those of
    an independent dense weighted least squares (Gauss-Newton from the truth, weight matrix the
    inverse of the block-diagonal matrix of the shrunk covariances at each input's own
    harmonics) to 1e-6 of a std."""
    rec = _record(design, 100, 0.3)
    m = mimo_response(rec, "oms", n_noise=24)
    res = _fit("fre", m)
    assert res.info["noise_correlation"] == "full" and res.converged
    model = aeframe.get_model("full", "flexwing")
    out = [model.output_names.index(o) for o in m.output_names]
    names = res.parameter_names
    free = [model.free_names.index(n) for n in names]
    # the blocks fitted: each input's own harmonics on the common grid
    own = np.stack([np.isclose(m.omega[:, None], o["omega"][None]).any(axis=1) for o in m.own],
                   axis=1)
    blocks = [(f, j) for f in range(m.omega.size) for j in range(3) if own[f, j]]
    floor = 1e-12 * np.abs(m.response).max()
    C = m.covariance.copy()
    C[:, :, range(5), range(5)] = np.transpose(np.maximum(m.std, floor), (0, 2, 1)) ** 2
    Cs = _shrink_reference(C, m.dof)
    Vinv = np.linalg.inv(scipy.linalg.block_diag(*[Cs[f, j] for f, j in blocks]))
    z = np.concatenate([m.response[f, :, j] for f, j in blocks])

    def stacked(theta):
        H, dH = model.sensitivities(m.omega, theta, sample_time=m.metadata["sample_time"])
        H, dH = H[:, out], dH[:, out][..., free]
        return (np.concatenate([H[f, :, j] for f, j in blocks]),
                np.concatenate([dH[f, :, j] for f, j in blocks]))

    theta = np.asarray(model.theta0, float).copy()
    for _ in range(20):
        H, S = stacked(theta)
        info = 2 * np.real(S.conj().T @ Vinv @ S)
        step = np.linalg.solve(info, 2 * np.real(S.conj().T @ Vinv @ (z - H)))
        theta[free] += step
        if np.max(np.abs(step) / np.sqrt(np.diag(np.linalg.inv(info)))) < 1e-9:
            break
    ref_cov = np.linalg.inv(2 * np.real(stacked(theta)[1].conj().T @ Vinv @ stacked(theta)[1]))
    ref_std = np.sqrt(np.diag(ref_cov))
    for i, n in enumerate(names):
        assert abs(res.estimates[n] - theta[free[i]]) < 1e-6 * ref_std[i], n
        assert res.std[n] == pytest.approx(ref_std[i], rel=1e-6), n
    # without the correlations: the per-point weighting of before (the diagonal only)
    none = _fit("fre", m, noise_correlation="none")
    assert none.info["noise_correlation"] == "none"
    assert "shrinkage" in res.info and 0 <= res.info["shrinkage"]["mean"] <= 1


def test_settings_are_checked(design):
    m = mimo_response(_record(design, 101, 0.3), "oms", n_noise=24)
    with pytest.raises(InputError, match="noise_correlation"):
        _fit("fre", m, noise_correlation="diagonal")
    with pytest.raises(InputError, match="noise_correlation='full'"):
        _fit("fre", m, noise_correlation="full", weighting="coherence")
    # White's sandwich of the whitened residuals: near the GLS bound on a well-modelled record
    gls, sw = _fit("fre", m), _fit("fre", m, covariance="sandwich")
    assert sw.covariance_kind == "sandwich" and sw.info["noise_correlation"] == "full"
    ratio = np.array([sw.std[n] / gls.std[n] for n in gls.parameter_names])
    assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio  # measured 0.87-1.07
    # auto with coherence weights: independent points (the sandwich needs them)
    assert _fit("fre", m, weighting="coherence").info["noise_correlation"] == "none"
    with pytest.warns(aeframe.core.errors.EstimationWarning, match="optimistic"):
        aeframe.get_estimator("fre", n_noise=8).fit(aeframe.get_model("full", "flexwing"),
                                                    _record(design, 101, 0.3))


@pytest.mark.slow
@pytest.mark.parametrize("sigma", [0.3, 1.0])
def test_fre_bounds_under_turbulence_match_the_monte_carlo_scatter(design, sigma):
    """20 records (seeds 100-119) per turbulence level. Measured (docs/multi_input.md Sec. 4):
    fre's Monte-Carlo std / mean reported std per derivative 0.90-1.04 (RMS over the nine 0.99) at
    0.3 m/s and 0.61-1.14 (RMS 0.92) at 1 m/s; before (independent points) 0.67-2.16 and
    0.71-2.38, RMS 1.31 and 1.30. The std of a 20-sample std is 16 %: per derivative the band is
    0.55-1.5 (3 sigma), the RMS over nine 0.75-1.33. fre's scatter is 2-18 % of fd-mle's, so
    fre - fd-mle is fd-mle's own error: within 1 fd-mle std as often as fd-mle is within 1 of
    the truth (55-60 %), asserted within 0.15 of it."""
    truth = aeframe.load_aircraft("flexwing").derivatives
    est, std, diff, fd_cov = [], [], [], []
    for seed in range(100, 120):
        rec = _record(design, seed, sigma)
        fd, fre = _fit("fd-mle", rec), _fit("fre", rec)
        assert fre.info["noise_correlation"] == "full"
        names = [n for n in fd.parameter_names if np.isfinite(fd.std[n])]
        est.append([fre.estimates[n] for n in names])
        std.append([fre.std[n] for n in names])
        diff.append([abs(fre.estimates[n] - fd.estimates[n]) / fd.std[n] for n in names])
        fd_cov.append([abs(fd.estimates[n] - truth[n]) / fd.std[n] for n in names])
    ratio = np.std(est, axis=0, ddof=1) / np.mean(std, axis=0)
    assert np.all((ratio > 0.55) & (ratio < 1.5)), dict(zip(names, ratio, strict=True))
    assert 0.75 < np.sqrt(np.mean(ratio**2)) < 1.33, ratio
    agree, fd_truth = np.mean(np.array(diff) < 1), np.mean(np.array(fd_cov) < 1)
    assert abs(agree - fd_truth) < 0.15, (agree, fd_truth)
    assert np.median(np.array(std) / np.std(np.array(est), axis=0)) < 1.5
