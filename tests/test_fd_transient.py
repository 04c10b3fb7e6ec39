"""The transient (leakage) term of a record's Fourier transform as fd-mle nuisance parameters.

References: dense per-frequency solves of C (jwI - A)^-1, the joint (theta, dx) least squares by
finite differences, a noise-free record of C2 simulated with scipy's zoh at dt/2 with the input
changing halfway between samples (the "zoh-mid" hold), and a Monte-Carlo of orthogonal
multisine records that start at trim and do not end there."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

import aeframe
from aeframe.core.errors import DataError, EstimationWarning, InputError
from aeframe.estimation.frequency import FrequencyProblem, as_frequency_data, frequency_view
from aeframe.studies import design

NOISE = {"alpha": 1e-3, "q": 1e-3, "a_z": 5e-3}


def scipy_zoh_mid_record(model, u, dt, noise=None, seed=0):
    """The model's record from rest by scipy's zoh at dt/2: the input held from halfway before a
    sample to halfway after it, outputs at the samples (states not back at trim at the end).
    Also returns the held record's transient vector x_0 - x_N + Gamma_h (u_N - u_0) (x_N the
    state one step after the last sample, u_N = u_{N-1} held on, Gamma_h the half step's input
    matrix): the exact recursion's on-bin leakage is dt C (zI - Phi)^{-1} z times it."""
    ss = model.statespace()
    A, B, C, D = (np.real(np.asarray(m)) for m in (ss.A, ss.B, ss.C, ss.D))
    Ad, Bd, _, _, _ = scipy.signal.cont2discrete((A, B, C, D), dt / 2, method="zoh")
    n = u.shape[0]
    uf = np.empty((2 * n, u.shape[1]))
    uf[0::2], uf[1::2] = u, np.vstack([u[1:], u[-1:]])
    x, y = np.zeros(A.shape[0]), np.empty((n, C.shape[0]))
    for m in range(2 * n):
        if m % 2 == 0:
            y[m // 2] = C @ x + D @ uf[m]
        x = Ad @ x + Bd @ uf[m]
    dx = -x + Bd @ (u[-1] - u[0])
    std = None
    if noise is not None:
        std = np.array([noise[o] for o in ss.output_names])
        y = y + np.random.default_rng(seed).standard_normal(y.shape) * std
    data = aeframe.TimeSeriesData(np.arange(n) * dt, u, y, list(ss.input_names),
                                  list(ss.output_names), noise_std=std,
                                  metadata={"input_hold": "zoh-mid", "source": "scipy record"})
    return data, dx


def fit(data, model, **settings):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)
        return aeframe.get_estimator("fd-mle", **settings).fit(model, data)


@pytest.fixture(scope="module")
def c2_record():
    exp = design.Experiment("c2", duration=20, sample_rate=50)
    u = np.atleast_2d(exp.input_samples().T).T
    return u, exp.dt


def test_basis_is_c_resolvent_over_the_input_transform(c2_record):
    u, dt = c2_record
    model = aeframe.get_model("rigid", "c2")
    data, _ = scipy_zoh_mid_record(model, u, dt)
    fd = as_frequency_data(data, model)
    prob = FrequencyProblem(model, fd, transient="estimate")
    assert prob.transient is not None
    G, _, _ = prob.transient.basis(model.theta0)
    ss = model.statespace()
    U = fd.metadata["input_transform"]
    # the held record's exact recursion: the discrete transient dt C (zI - e^{A dt})^{-1} z / U
    Phi = scipy.linalg.expm(ss.A * dt)
    ref = np.array([dt * ss.C @ np.linalg.inv(np.exp(1j * w * dt) * np.eye(ss.A.shape[0]) - Phi)
                    * np.exp(1j * w * dt) / Uk for w, Uk in zip(fd.omega, U, strict=True)])
    np.testing.assert_allclose(G, ref, rtol=1e-10, atol=1e-14 * np.abs(ref).max())


def test_projected_information_is_the_joint_problems_schur_complement(c2_record):
    """Fisher of theta with dx projected out = the (theta, dx) joint Fisher's Schur complement,
    the joint Jacobian by central differences of z - H(theta) - G(theta) dx."""
    u, dt = c2_record
    model = aeframe.get_model("rigid", "c2")
    data, _ = scipy_zoh_mid_record(model, u, dt, NOISE)
    fd = as_frequency_data(data, model)
    view, _ = frequency_view(model, fd)
    prob = FrequencyProblem(view, fd, "known", transient="estimate")
    th = model.theta0 * 1.03
    pt = prob.start(th)
    assert pt.transient is not None
    dx = pt.transient["dx"]
    W = prob.W[:, :, 0]
    ss0 = model.statespace()
    n, k = ss0.A.shape[0], th.size

    def resid(p):
        m = aeframe.get_model("rigid", "c2", values=dict(zip(model.free_names, p[:k],
                                                                strict=True)))
        ss = m.statespace()
        H = m.frequency_response(fd.omega, sample_time=dt)[:, :, 0]
        Phi = scipy.linalg.expm(ss.A * dt)
        G = np.array([dt * ss.C @ np.linalg.solve(np.exp(1j * w * dt) * np.eye(n) - Phi, p[k:])
                      * np.exp(1j * w * dt) / Uk
                      for w, Uk in zip(fd.omega, fd.metadata["input_transform"], strict=True)])
        return fd.response[:, :, 0] - H - G

    p0 = np.concatenate([th, dx])
    np.testing.assert_allclose(resid(p0), pt.e[:, :, 0], rtol=1e-8,
                               atol=1e-10 * np.abs(pt.e).max())
    J = []
    for i in range(p0.size):
        h = 1e-6 * max(abs(p0[i]), 1e-3)
        e = np.zeros_like(p0)
        e[i] = h
        J.append(-(resid(p0 + e) - resid(p0 - e)) / (2 * h))
    J = np.stack(J, axis=-1)
    F = 2 * np.real(np.einsum("fyk,fy,fyl->kl", np.conj(J), W, J))
    schur = F[:k, :k] - F[:k, k:] @ np.linalg.pinv(F[k:, k:], rcond=1e-12) @ F[k:, :k]
    np.testing.assert_allclose(prob.fisher(pt), schur, rtol=2e-5)
    # the weighted least-squares dx: no gradient left in the dx directions
    g = np.real(np.einsum("fyk,fy,fy->k", np.conj(J[..., k:]), W, pt.e[:, :, 0]))
    assert np.max(np.abs(g)) < 1e-8 * np.sqrt(np.max(np.abs(np.diag(F[k:, k:]))))


@pytest.mark.parametrize("name", ["rigid", "full"])
def test_noise_free_record_not_ending_at_trim_is_recovered(c2_record, name):
    """Measured: 'estimate' within 2.4e-4 relative (Cz_q; the others <= 7e-5), 'none' off by up
    to 24 % (Cz_q), 7-100 CRB std at C2's sensor noise."""
    u, dt = c2_record
    model = aeframe.get_model(name, "c2")
    data, dx = scipy_zoh_mid_record(model, u, dt)
    assert np.linalg.norm(dx) > 1e-2            # the record does not end at trim
    truth = model.theta0
    est = fit(data, model, transient="estimate")
    none = fit(data, model, transient="none")
    assert est.info["transient"] == "estimated" and none.info["transient"] == "none"
    e = np.array([est.estimates[p] for p in model.free_names])
    np.testing.assert_allclose(e, truth, rtol=5e-4)
    # the std at C2's sensor noise (the same record with noise, the transient estimated)
    noisy, _ = scipy_zoh_mid_record(model, u, dt, NOISE, seed=1)
    std = np.array([fit(noisy, model, noise="known").std[p] for p in model.free_names])
    off = np.abs(np.array([none.estimates[p] for p in model.free_names]) - truth) / std
    assert off.max() > 20, off
    # dx is reported: the exact recursion's transient vector (scipy_zoh_mid_record), to the
    # fit's convergence
    assert len(est.info["transient_dx"]) == len(est.info["transient_dx_std"]) == dx.size
    np.testing.assert_allclose(est.info["transient_dx"], dx, rtol=1e-5,
                               atol=1e-5 * np.abs(dx).max())


def test_auto_estimates_for_records_only_and_bad_modes_are_named(c2_record):
    model = aeframe.get_model("rigid", "c2")
    exact = aeframe.get_datasource("simulated-frequency", aircraft="c2").load()
    a, b = fit(exact, model), fit(exact, model, transient="none")
    assert a.info["transient"].startswith("none (the data are not") and "transient_dx" not in a.info
    assert a.estimates == b.estimates and a.std == b.std
    with pytest.raises(DataError, match="transient"):
        fit(exact, model, transient="estimate")
    u, dt = c2_record
    data, _ = scipy_zoh_mid_record(model, u, dt)
    assert fit(data, model).info["transient"] == "estimated"
    off = data.to_frequency_data(omega=np.linspace(1.0, 10.0, 40) + 0.01)
    assert fit(off, model).info["transient"].startswith("none (the frequencies are off")
    with pytest.raises(DataError, match="1/T grid"):
        fit(off, model, transient="estimate")
    with pytest.raises(InputError, match="transient"):
        fit(data, model, transient="yes")


@pytest.mark.slow
def test_monte_carlo_bias_and_std_calibration_with_the_transient_estimated():
    """30 C2 records (full model, 20 s orthogonal multisine at 50 Hz, sensor noise, start at
    trim, states not back at trim): with the transient estimated every derivative's mean error
    is within 0.7 MC std and MC std / reported std within 0.75-1.33; without it the bias is
    over 10 std (measured: Cm_alpha 35 std)."""
    exp = design.Experiment("c2", duration=20, sample_rate=50)
    u = exp.input_samples()
    names = aeframe.get_model("full", "c2").free_names
    truth = aeframe.get_model("full", "c2").theta0
    out = {}
    for tr in ("estimate", "none"):
        E, S = [], []
        for s in range(30):
            d = aeframe.get_datasource("simulated-time", aircraft="c2", model="full",
                                       sample_rate=50.0, input=u, noise_std=NOISE,
                                       seed=5000 + s).load()
            r = fit(d, aeframe.get_model("full", "c2"), noise="known", covariance="white",
                    transient=tr)
            E.append([r.estimates[p] for p in names])
            S.append([r.std[p] for p in names])
        E, S = np.array(E), np.array(S)
        emp = E.std(axis=0, ddof=1)
        out[tr] = ((E.mean(axis=0) - truth) / emp, emp / S.mean(axis=0))
    bias, ratio = out["estimate"]
    assert np.all(np.abs(bias) < 0.7), bias
    assert np.all((ratio > 0.75) & (ratio < 1.33)), ratio
    assert np.max(np.abs(out["none"][0])) > 10, out["none"][0]
