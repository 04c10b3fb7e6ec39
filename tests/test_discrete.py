"""aeframe.lti.discrete against independent references: scipy's matrix exponential and
cont2discrete, python-control's c2d/forced_response, scipy.signal.dlsim, a fine-grid ZOH
simulation of delayed inputs, a plain sequential loop, and central finite differences of the
simulation for every sensitivity."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from aeframe.core.errors import InputError
from aeframe.lti import discrete as dsc

control = pytest.importorskip("control")


def random_system(rng: np.random.Generator, n: int = 4, m: int = 2, p: int = 3, shift: float = 0.5):
    """A stable random system (eigenvalues moved left of -shift)."""
    A = rng.standard_normal((n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + shift) * np.eye(n)
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), rng.standard_normal((p, m))


class Parametrized:
    """``A(theta) = A0 + sum theta_i Ai`` etc. with random directions (independent of aeframe)."""

    def __init__(self, rng, n=3, m=2, p=2, k=3):
        self.base = random_system(rng, n, m, p, shift=1.0)
        self.dirs = [tuple(0.3 * rng.standard_normal(x.shape) for x in self.base) for _ in range(k)]
        self.k = k

    def abcd(self, theta):
        return tuple(x + sum(t * d[i] for t, d in zip(theta, self.dirs, strict=True))
                     for i, x in enumerate(self.base))

    def jac(self):
        return tuple(np.stack([d[i] for d in self.dirs]) for i in range(4))


def test_expm_batch_matches_scipy_over_norms():
    rng = np.random.default_rng(0)
    M = rng.standard_normal((40, 5, 5)) * np.logspace(-4, 1.5, 40)[:, None, None]
    ref = np.stack([scipy.linalg.expm(m) for m in M])
    got = dsc.expm_batch(M)
    scale = np.max(np.abs(ref), axis=(1, 2), keepdims=True)
    assert np.max(np.abs(got - ref) / scale) < 1e-12
    # a stack of one norm class (the Pade-13 branch with per-matrix scaling) and complex input
    Mc = 3.0 * (rng.standard_normal((6, 4, 4)) + 1j * rng.standard_normal((6, 4, 4)))
    refc = np.stack([scipy.linalg.expm(m) for m in Mc])
    assert np.max(np.abs(dsc.expm_batch(Mc) - refc) / np.abs(refc).max()) < 1e-12


def test_expm_batch_rejects_non_square():
    with pytest.raises(InputError, match="square"):
        dsc.expm_batch(np.zeros((3, 2, 4)))


def test_zoh_matches_cont2discrete_and_control_c2d():
    rng = np.random.default_rng(1)
    systems = [random_system(rng) for _ in range(5)]
    A, B, C, D = (np.stack(x) for x in zip(*systems, strict=True))
    dt = 0.05
    Phi, Gam = dsc.zoh(A, B, dt)
    for i, (a, b, c, d) in enumerate(systems):
        Ad, Bd, *_ = scipy.signal.cont2discrete((a, b, c, d), dt, method="zoh")
        np.testing.assert_allclose(Phi[i], Ad, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Gam[i], Bd, rtol=1e-12, atol=1e-14)
        sd = control.c2d(control.ss(a, b, c, d), dt, method="zoh")
        np.testing.assert_allclose(Phi[i], sd.A, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(Gam[i], sd.B, rtol=1e-10, atol=1e-13)


def test_simulation_matches_dlsim_and_forced_response_batched():
    rng = np.random.default_rng(2)
    systems = [random_system(rng, n=4, m=2, p=3) for _ in range(3)]
    A, B, C, D = (np.stack(x) for x in zip(*systems, strict=True))
    dt, N = 0.02, 777                        # odd length: the doubling pads
    u = rng.standard_normal((N, 2))
    x0 = rng.standard_normal((3, 4))
    sim = dsc.simulate(dsc.sample(A, B, C, D, dt), u, x0)
    t = np.arange(N) * dt
    for i, (a, b, c, d) in enumerate(systems):
        Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((a, b, c, d), dt, method="zoh")
        _, y_ref, x_ref = scipy.signal.dlsim((Ad, Bd, Cd, Dd, dt), u, t, x0[i])
        np.testing.assert_allclose(sim.y[i], y_ref, rtol=1e-9, atol=1e-10 * np.abs(y_ref).max())
        np.testing.assert_allclose(sim.x[i], x_ref, rtol=1e-9, atol=1e-10 * np.abs(x_ref).max())
        # python-control: its own ZOH discretization and discrete-time simulation (its
        # continuous forced_response interpolates inputs linearly, a first-order hold)
        sd = control.c2d(control.ss(a, b, c, d), dt, method="zoh")
        resp = control.forced_response(sd, t, u.T, X0=x0[i])
        yc = np.atleast_2d(resp.outputs).T
        np.testing.assert_allclose(sim.y[i], yc, rtol=1e-7, atol=1e-8 * np.abs(yc).max())


def test_linear_recurrence_equals_sequential_loop():
    rng = np.random.default_rng(3)
    for N in (1, 2, 3, 64, 1001):
        Phi = rng.standard_normal((2, 3, 3)) * 0.4
        d = rng.standard_normal((2, 4, N, 3))
        x0 = rng.standard_normal((2, 4, 3))
        got = dsc.linear_recurrence(Phi, d, x0)
        ref = np.empty_like(d)
        for b in range(2):
            for c in range(4):
                x = x0[b, c].copy()
                for k in range(N):
                    ref[b, c, k] = x
                    x = Phi[b] @ x + d[b, c, k]
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_split_delay():
    k, f = dsc.split_delay([0.0, 0.25, -0.05, 0.3, 3 * 0.1], 0.1)
    np.testing.assert_array_equal(k, [0, 2, -1, 3, 3])
    np.testing.assert_allclose(f, [0.0, 0.5, 0.5, 0.0, 0.0], atol=1e-12)
    with pytest.raises(InputError, match="finite"):
        dsc.split_delay(np.nan, 0.1)
    with pytest.raises(InputError, match="sample interval"):
        dsc.split_delay(0.1, 0.0)


def fine_grid_reference(a, b, c, d, u, dt, tau, x0=None, r=40):
    """Sampled response of a ZOH input delayed by ``tau`` (a multiple of ``dt / r``), from an
    exact ZOH simulation on a grid ``r`` times finer (scipy dlsim), then sampled."""
    N, m = u.shape
    h = dt / r
    fine_n = N * r
    tf = np.arange(fine_n) * h
    uf = np.empty((fine_n, m))
    for j in range(m):
        idx = np.floor((tf - tau[j]) / dt + 1e-9).astype(int)   # held sample active at t - tau
        uf[:, j] = u[np.clip(idx, 0, N - 1), j]
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((a, b, c, d), h, method="zoh")
    _, y, _ = scipy.signal.dlsim((Ad, Bd, Cd, Dd, h), uf, tf, x0)
    return y[::r]


@pytest.mark.parametrize("tau_samples", [(0.0, 0.0), (0.25, 2.5), (-0.5, 1.0), (3.75, -0.5)])
def test_fractional_delay_is_exact_for_held_inputs(tau_samples):
    rng = np.random.default_rng(4)
    a, b, c, d = random_system(rng, n=3, m=2, p=2)
    dt, N = 0.1, 120
    u = rng.standard_normal((N, 2))
    tau = np.array(tau_samples) * dt
    sim = dsc.simulate(dsc.sample(a, b, c, d, dt, tau), u)
    ref = fine_grid_reference(a, b, c, d, u, dt, tau)
    np.testing.assert_allclose(sim.y[0], ref, rtol=1e-9, atol=1e-10 * np.abs(ref).max())


def test_mid_interval_hold_is_a_half_sample_advance():
    """tau = -dt/2 reproduces the half-step construction Phi_h^2, Phi_h Gamma_h, Gamma_h."""
    rng = np.random.default_rng(5)
    a, b, c, d = random_system(rng, n=3, m=1, p=2)
    dt = 0.04
    s = dsc.sample(a, b, c, d, dt, [-dt / 2])
    Ph = scipy.linalg.expm(a * dt / 2)
    Gh = scipy.signal.cont2discrete((a, b, c, d), dt / 2, method="zoh")[1]
    np.testing.assert_allclose(s.Phi[0], Ph @ Ph, rtol=1e-12)
    np.testing.assert_allclose(s.Gamma0[0], Gh, rtol=1e-11)       # acts on u[n + 1]
    np.testing.assert_allclose(s.Gamma1[0], Ph @ Gh, rtol=1e-11)  # acts on u[n]
    assert s.shift[0, 0] == -1 and s.frac[0, 0] == 0.5


def _sens_case(delay=None):
    rng = np.random.default_rng(6)
    par = Parametrized(rng)
    theta = np.array([0.1, -0.2, 0.05])
    u = np.cumsum(rng.standard_normal((300, 2)), axis=0) * 0.1
    x0 = rng.standard_normal(3)
    return par, theta, u, x0, 0.05, delay


@pytest.fixture(params=["augmented", "separate"])
def route(request, monkeypatch):
    """Both implementations of simulate_sensitivities: one augmented recursion (small systems)
    and the state followed by the sensitivity columns (larger ones)."""
    if request.param == "separate":
        monkeypatch.setattr(dsc, "_AUGMENT_MAX", 0)
    return request.param


@pytest.mark.parametrize("delay", [None, (0.012, 0.0), (-0.025, 0.13), (-0.025, -0.025)])
def test_parameter_and_initial_state_sensitivities_match_central_differences(delay, route):
    par, theta, u, x0, dt, tau = _sens_case(delay)
    dA, dB, dC, dD = par.jac()
    s = dsc.sample(*par.abcd(theta), dt, tau, dA=dA, dB=dB, dC=dC, dD=dD)
    sim = dsc.simulate_sensitivities(s, u, x0)

    def y(th, x=x0):
        return dsc.simulate(dsc.sample(*par.abcd(th), dt, tau), u, x).y[0]

    scale = np.abs(sim.y).max()
    for i in range(par.k):
        h = 1e-6
        e = np.zeros(par.k)
        e[i] = h
        fd = (y(theta + e) - y(theta - e)) / (2 * h)
        np.testing.assert_allclose(sim.dy_dtheta[0, :, :, i], fd, rtol=1e-6, atol=1e-7 * scale)
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1.0
        # y is affine in x0: a unit difference is exact
        np.testing.assert_allclose(sim.dy_dx0[0, :, :, i], y(theta, x0 + e) - y(theta, x0),
                                   rtol=1e-9, atol=1e-10 * scale)
    np.testing.assert_allclose(sim.y[0], y(theta), rtol=1e-12, atol=1e-13 * scale)


def test_delay_sensitivity_matches_central_differences_of_the_state_part(route):
    """dy/dtau inside a sample interval (the shift constant), for outputs without feed-through."""
    par, theta, u, x0, dt, _ = _sens_case()
    A, B, C, _ = par.abcd(theta)
    D = np.zeros((C.shape[0], B.shape[1]))
    tau = np.array([0.3 * dt, 2.6 * dt])
    dA, dB, dC, dD = par.jac()
    s = dsc.sample(A, B, C, D, dt, tau, dA=dA, dB=dB, dC=dC, dD=0 * dD, delay_sensitivity=True)
    sim = dsc.simulate_sensitivities(s, u, x0, delay_sensitivity=True)
    for j in range(2):
        h = 1e-5 * dt
        e = np.zeros(2)
        e[j] = h
        yp = dsc.simulate(dsc.sample(A, B, C, D, dt, tau + e), u, x0).y[0]
        ym = dsc.simulate(dsc.sample(A, B, C, D, dt, tau - e), u, x0).y[0]
        fd = (yp - ym) / (2 * h)
        np.testing.assert_allclose(sim.dy_ddelay[0, :, :, j], fd, rtol=1e-5,
                                   atol=1e-7 * np.abs(fd).max())


def test_batched_sampling_equals_one_set_at_a_time(route):
    par, theta, u, x0, dt, _ = _sens_case()
    thetas = theta + 0.05 * np.arange(4)[:, None]
    mats = [par.abcd(t) for t in thetas]
    A, B, C, D = (np.stack(x) for x in zip(*mats, strict=True))
    dA, dB, dC, dD = par.jac()
    tau = np.array([[0.01, 0.0]] * 4) * np.arange(1, 5)[:, None]
    sb = dsc.sample(A, B, C, D, dt, tau, dA=dA, dB=dB, dC=dC, dD=dD, delay_sensitivity=True)
    simb = dsc.simulate_sensitivities(sb, u, x0, delay_sensitivity=True)
    for i in range(4):
        s1 = dsc.sample(*mats[i], dt, tau[i], dA=dA, dB=dB, dC=dC, dD=dD, delay_sensitivity=True)
        sim1 = dsc.simulate_sensitivities(s1, u, x0, delay_sensitivity=True)
        for f in ("y", "dy_dtheta", "dy_dx0", "dy_ddelay"):
            np.testing.assert_allclose(getattr(simb, f)[i], getattr(sim1, f)[0], rtol=1e-12,
                                       atol=1e-13)


def test_more_outputs_than_states_and_fewer(route):
    """dy/dx0 by the direct columns (p >= n) and by the transposed Markov recursion (p < n)."""
    rng = np.random.default_rng(8)
    for p in (1, 5):
        A, B, C, D = random_system(rng, n=3, m=1, p=p)
        dA = 0.1 * rng.standard_normal((2, 3, 3))
        s = dsc.sample(A, B, C, D, 0.1, [-0.05], dA=dA, dB=np.zeros((2, 3, 1)))
        u = rng.standard_normal((50, 1))
        sim = dsc.simulate_sensitivities(s, u)
        ref = np.stack([C @ np.linalg.matrix_power(s.Phi[0], t) for t in range(50)])
        np.testing.assert_allclose(sim.dy_dx0[0], ref, rtol=1e-10, atol=1e-12)


def test_held_inputs_are_reusable_and_checked():
    a, b, c, d = random_system(np.random.default_rng(9), n=2, m=2, p=1)
    s = dsc.sample(a, b, c, d, 0.1, [0.03, -0.05])
    u = np.random.default_rng(10).standard_normal((40, 2))
    h = dsc.held_inputs(u, s.shift, s.frac)
    np.testing.assert_array_equal(dsc.simulate(s, h).y, dsc.simulate(s, u).y)
    with pytest.raises(InputError, match="other delays"):
        dsc.simulate(dsc.sample(a, b, c, d, 0.1), h)


def test_sensitivity_discretization_is_the_derivative_of_zoh():
    """Phi', Gamma' from the augmented exponential equal central differences of zoh()."""
    par, theta, *_ = _sens_case()
    A, B, _, _ = par.abcd(theta)
    dA, dB, _, _ = par.jac()
    Phi, Gam, dPhi, dGam = dsc.zoh_sensitivities(A[None], B[None], dA, dB, 0.07)
    for i in range(par.k):
        h = 1e-6
        e = np.zeros(par.k)
        e[i] = h
        Pp, Gp = dsc.zoh(par.abcd(theta + e)[0], par.abcd(theta + e)[1], 0.07)
        Pm, Gm = dsc.zoh(par.abcd(theta - e)[0], par.abcd(theta - e)[1], 0.07)
        np.testing.assert_allclose(dPhi[0, i], (Pp - Pm) / (2 * h), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(dGam[0, i], (Gp - Gm) / (2 * h), rtol=1e-6, atol=1e-9)


def test_bad_inputs_are_named_errors():
    a, b, c, d = random_system(np.random.default_rng(7), n=2, m=1, p=1)
    s = dsc.sample(a, b, c, d, 0.1)
    with pytest.raises(InputError, match="channel"):
        dsc.simulate(s, np.zeros((10, 3)))
    with pytest.raises(InputError, match="derivatives"):
        dsc.simulate_sensitivities(s, np.zeros((10, 1)))
    with pytest.raises(InputError, match="sample interval"):
        dsc.zoh(a, b, -1.0)


def test_expm_frechet_rank1_matches_scipy():
    """exp(M) and its Fréchet derivatives in rank-one directions u v^T against scipy's
    expm / expm_frechet, across the norms that select each Taylor degree and the squarings."""
    rng = np.random.default_rng(7)
    n, p = 9, 5
    for scale in (1e-3, 0.05, 0.3, 0.49, 4.0, 40.0):
        M = rng.standard_normal((n, n))
        M *= scale / np.max(np.sum(np.abs(M), axis=0))
        U, V = rng.standard_normal((n, p)), rng.standard_normal((p, n))
        E, L = dsc.expm_frechet_rank1(M, U, V)
        ref = scipy.linalg.expm(M)
        assert np.max(np.abs(E - ref)) < 1e-13 * np.max(np.abs(ref))
        for j in range(p):
            Lref = scipy.linalg.expm_frechet(M, np.outer(U[:, j], V[j]), compute_expm=False)
            assert np.max(np.abs(L[j] - Lref)) < 1e-12 * np.max(np.abs(Lref))
