"""State-space assembly, residualization and frequency responses against independent references.

References: the matrices of Eqs. (1), (2) and (5) re-derived entry by entry from the made-up
numbers in ``conftest.TINY_SPEC``; the note's closed-form Eq. (4); python-control's
``modred(..., 'matchdc')`` and ``dcgain``; a plain per-frequency solve.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

import aeframe
from aeframe.aero.aircraft import Aircraft
from aeframe.lti.engine import SchurFrequencyResponse
from aeframe.lti.statespace import freqresp

RTOL = 1e-12


def val(q):
    """Value of a spec entry that may be a (value, unit) pair (all SI in the specs)."""
    return q[0] if isinstance(q, tuple) else q


def hand_statespace(spec: dict):
    """A, B, C, D of Eqs. (1a), (1b), (2) and (5) written out entry by entry.

    States [alpha, q, eta_1..eta_n, etadot_1..etadot_n], input delta, outputs alpha, q, a_z [g].
    """
    u, rho, g = (val(spec["flight"][k]) for k in ("airspeed", "density", "gravity"))
    m, Iy = val(spec["mass"]["mass"]), val(spec["mass"]["pitch_inertia"])
    S, c = val(spec["geometry"]["wing_area"]), val(spec["geometry"]["chord"])
    d = spec["derivatives"]
    modes = spec["modes"]
    n = len(modes)
    tau = c / (2 * u)                      # q and eta-dot enter non-dimensionally as x c/2u
    kz = rho * u * S / (2 * m)             # (1a) factor
    km = rho * u**2 * S * c / (2 * Iy)     # (1b) factor
    A = np.zeros((2 + 2 * n, 2 + 2 * n))
    B = np.zeros((2 + 2 * n, 1))
    ia, iq = 0, 1

    def ie(i):
        return 2 + i

    def ied(i):
        return 2 + n + i

    # (1a)  alpha' = q + kz [Cz_a a + Cz_q q tau + Cz_d d + sum Cz_eta_i eta_i + Cz_etadot_i etadot_i tau]
    A[ia, ia] = kz * d["Cz_alpha"]
    A[ia, iq] = 1.0 + kz * d["Cz_q"] * tau
    B[ia, 0] = kz * d["Cz_delta"]
    # (1b)  q' = km [Cm_a a + Cm_q q tau + Cm_d d + sum Cm_eta_i eta_i + Cm_etadot_i etadot_i tau]
    A[iq, ia] = km * d["Cm_alpha"]
    A[iq, iq] = km * d["Cm_q"] * tau
    B[iq, 0] = km * d["Cm_delta"]
    for i, md in enumerate(modes):
        A[ia, ie(i)] = kz * md["Cz_eta"]
        A[ia, ied(i)] = kz * md["Cz_etadot"] * tau
        A[iq, ie(i)] = km * md["Cm_eta"]
        A[iq, ied(i)] = km * md["Cm_etadot"] * tau
        # (2)  eta_i'' = -2 zeta w eta_i' - w^2 eta_i + k_i [C^i_a a + C^i_q q tau + C^i_d d
        #                 + sum_j C^i_eta_j eta_j + C^i_etadot_j etadot_j tau]
        w, z, M = val(md["omega"]), md["zeta"], val(md["generalized_mass"])
        k = rho * u**2 * S * c / (2 * M)
        A[ie(i), ied(i)] = 1.0
        A[ied(i), ia] = k * md["C_alpha"]
        A[ied(i), iq] = k * md["C_q"] * tau
        B[ied(i), 0] = k * md["C_delta"]
        for j in range(n):
            A[ied(i), ie(j)] = k * md["C_eta"][j] - (w**2 if i == j else 0.0)
            A[ied(i), ied(j)] = k * md["C_etadot"][j] * tau - (2 * z * w if i == j else 0.0)
    # (5)  a_z = (u/g)(alpha' - q), in g
    C = np.zeros((3, 2 + 2 * n))
    D = np.zeros((3, 1))
    C[0, ia] = 1.0
    C[1, iq] = 1.0
    C[2] = (u / g) * A[ia]
    C[2, iq] -= u / g
    D[2, 0] = (u / g) * B[ia, 0]
    return A, B, C, D


def closed_form_eq4(spec: dict) -> tuple[float, dict[str, float]]:
    """The note's Eq. (4) for a one-mode aircraft: F and the equivalent derivatives."""
    u, rho = val(spec["flight"]["airspeed"]), val(spec["flight"]["density"])
    S, c = val(spec["geometry"]["wing_area"]), val(spec["geometry"]["chord"])
    (md,) = spec["modes"]
    M, w = val(md["generalized_mass"]), val(md["omega"])
    F = 1.0 / (2 * M * w**2 / (rho * u**2 * S * c) - md["C_eta"][0])
    d = spec["derivatives"]
    out = {}
    for x, cx in (("alpha", md["C_alpha"]), ("q", md["C_q"]), ("delta", md["C_delta"])):
        out[f"Cz_{x}"] = d[f"Cz_{x}"] + F * md["Cz_eta"] * cx
        out[f"Cm_{x}"] = d[f"Cm_{x}"] + F * md["Cm_eta"] * cx
    return F, out


def rigid_with(ac: Aircraft, derivatives: dict[str, float]) -> Aircraft:
    """The aircraft with no modes and the given rigid derivatives."""
    r = ac.rigid_only()
    r.derivatives = dict(derivatives)
    return r


# ---------------------------------------------------------------------------------------------
# Eqs. (1), (2), (5) by hand
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["two", "one"])
def test_full_model_matrices_equal_hand_derivation(which, tiny_spec, tiny1_spec, to_toml):
    spec = tiny_spec if which == "two" else tiny1_spec
    ss = aeframe.get_model("full", aeframe.parse_aircraft(to_toml(spec))).statespace()
    A, B, C, D = hand_statespace(spec)
    n = len(spec["modes"])
    assert ss.state_names == (["alpha", "q"] + [f"eta_{i}" for i in range(1, n + 1)]
                              + [f"etadot_{i}" for i in range(1, n + 1)])
    assert ss.output_names == ["alpha", "q", "a_z"] and ss.input_names == ["delta"]
    for got, ref, name in ((ss.A, A, "A"), (ss.B, B, "B"), (ss.C, C, "C"), (ss.D, D, "D")):
        np.testing.assert_allclose(got, ref, rtol=RTOL, atol=1e-14 * np.abs(ref).max(), err_msg=name)


def test_units_are_converted_before_assembly(tiny_spec, to_toml):
    """The same aircraft written in imperial units assembles to the same SI matrices."""
    ft, slug = 0.3048, 14.593902937206364
    spec = tiny_spec
    imp = {**spec, "flight": dict(spec["flight"]), "mass": dict(spec["mass"]),
           "geometry": dict(spec["geometry"]), "modes": [dict(m) for m in spec["modes"]]}
    imp["flight"]["airspeed"] = (100.0 / ft, "ft/s")
    imp["flight"]["density"] = (1.2 * ft**3 / slug, "slug/ft^3")
    imp["mass"]["mass"] = (20000.0 / slug, "slug")
    imp["geometry"]["wing_area"] = (50.0 / ft**2, "ft^2")
    imp["geometry"]["chord"] = (3.0 / ft, "ft")
    imp["modes"][0]["omega"] = (15.0 / (2 * np.pi), "Hz")
    imp["modes"][1]["omega"] = (np.rad2deg(25.0), "deg/s")
    imp["modes"][0]["generalized_mass"] = (2.0e4 / (slug * ft**2), "slug*ft^2")
    a = aeframe.get_model("full", aeframe.parse_aircraft(to_toml(imp))).statespace()
    A, B, C, D = hand_statespace(spec)
    np.testing.assert_allclose(a.A, A, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(a.C, C, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("name,opts", [("full", {}), ("truncated", {"keep": [2]}),
                                       ("residualized", {}), ("residualized", {"keep": [1]}),
                                       ("rigid", {})])
def test_az_is_u_over_g_times_alpha_dot_minus_q(name, opts, tiny, omega):
    """Eq. (5) on the responses: a_z(jw) = (u/g)(jw alpha(jw) - q(jw)), independent of C, D."""
    H = aeframe.get_model(name, tiny, **opts).frequency_response(omega)
    ref = tiny.airspeed / tiny.gravity * (1j * omega * H[:, 0, 0] - H[:, 1, 0])
    np.testing.assert_allclose(H[:, 2, 0], ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


# ---------------------------------------------------------------------------------------------
# Residualization: Eq. (4) closed form, several modes against matchdc
# ---------------------------------------------------------------------------------------------
def test_one_residualized_mode_equals_closed_form_eq4(tiny1_spec, to_toml):
    ac = aeframe.parse_aircraft(to_toml(tiny1_spec))
    F, ref = closed_form_eq4(tiny1_spec)
    np.testing.assert_allclose(ac.flexibility_index(), [F], rtol=RTOL)
    got = aeframe.equivalent_derivatives(ac)
    for k, v in ref.items():
        assert got[k] == pytest.approx(v, rel=RTOL), k
    res = aeframe.get_model("residualized", ac)
    for k, v in res.equivalent_derivatives().items():
        assert v == pytest.approx(ref[k], rel=RTOL), k
    np.testing.assert_allclose(res.flexibility_index(), [F], rtol=RTOL)
    # the residualized model's 2x2 rigid block is Eqs. (1) with C' in place of C (hand-built)
    spec_eq = {**tiny1_spec, "derivatives": ref, "modes": []}
    A, B, C, D = hand_statespace(spec_eq)
    ss = res.statespace()
    assert ss.A.shape == (2, 2)
    for got, want in ((ss.A, A), (ss.B, B), (ss.C, C), (ss.D, D)):
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-14)


@pytest.mark.parametrize("aircraft", ["tiny", "c2", "c3"])
def test_all_modes_residualized_equals_matchdc(aircraft, request):
    """Several coupled modes: equivalent derivatives (one linear solve) give the rigid model that
    python-control's matchdc reduction of the full model gives, hence the same DC gain."""
    ac = request.getfixturevalue("tiny") if aircraft == "tiny" else aeframe.load_aircraft(aircraft)
    full = aeframe.get_model("full", ac).statespace()
    sys = control.ss(full.A, full.B, full.C, full.D)
    n = ac.n_modes
    red = control.modred(sys, list(range(2, 2 + 2 * n)), "matchdc")
    eq = aeframe.get_model("rigid", rigid_with(ac, aeframe.equivalent_derivatives(ac))).statespace()
    for m in "ABCD":
        np.testing.assert_allclose(getattr(eq, m), getattr(red, m), rtol=1e-9, atol=1e-12, err_msg=m)
    np.testing.assert_allclose(control.dcgain(control.ss(eq.A, eq.B, eq.C, eq.D)),
                               control.dcgain(sys), rtol=1e-9)


def test_equivalent_derivatives_of_a_subset_match_matchdc_of_the_truncated_model(tiny):
    """``residualize=[1]`` folds mode 1 in and drops mode 2: matchdc of the mode-1 truncated model."""
    tr = aeframe.get_model("truncated", tiny, keep=[1]).statespace()
    red = control.modred(control.ss(tr.A, tr.B, tr.C, tr.D), [2, 3], "matchdc")
    eq = aeframe.get_model("rigid", rigid_with(tiny, aeframe.equivalent_derivatives(tiny, [1])))
    np.testing.assert_allclose(eq.statespace().A, red.A, rtol=1e-10)
    np.testing.assert_allclose(eq.statespace().B, red.B, rtol=1e-10)


def test_equivalent_derivatives_tend_to_rigid_like_inverse_omega_squared(tiny):
    """omega_i -> infinity (Aircraft.with_frequency_scale): C' -> C with error ~ 1/omega^2, F too."""
    rigid = np.array([tiny.derivatives[k] for k in aeframe.RIGID_DERIVATIVES])
    scales = np.array([8.0, 16.0, 32.0, 64.0, 128.0])
    err, F = [], []
    for s in scales:
        ac = tiny.with_frequency_scale(s)
        eq = aeframe.equivalent_derivatives(ac)
        err.append([eq[k] - tiny.derivatives[k] for k in aeframe.RIGID_DERIVATIVES])
        F.append(ac.flexibility_index())
    err, F = np.abs(np.array(err)), np.array(F)
    assert np.all(err[-1] < 1e-3 * np.abs(rigid))
    # halving 1/omega divides the error by 4: s^2 * err converges
    ratio = err[:-1] / err[1:]
    np.testing.assert_allclose(ratio[-1], 4.0, rtol=0.01)
    assert np.all(np.abs(ratio - 4.0) < 4.0 * 0.1)
    np.testing.assert_allclose(F[:-1] / F[1:], 4.0, rtol=0.01)


def test_flexibility_index_closed_form(tiny_spec, to_toml):
    ac = aeframe.parse_aircraft(to_toml(tiny_spec))
    u, rho = val(tiny_spec["flight"]["airspeed"]), val(tiny_spec["flight"]["density"])
    S, c = val(tiny_spec["geometry"]["wing_area"]), val(tiny_spec["geometry"]["chord"])
    for i, md in enumerate(tiny_spec["modes"]):
        K = 2 * val(md["generalized_mass"]) * val(md["omega"]) ** 2 / (rho * u**2 * S * c)
        F = 1.0 / (K - md["C_eta"][i])
        assert ac.flexibility_index()[i] == pytest.approx(F, rel=RTOL)
        assert aeframe.modal_system(ac).flexibility_index()[i] == pytest.approx(F, rel=RTOL)


# ---------------------------------------------------------------------------------------------
# frequency-response engines against python-control and a per-frequency loop
# ---------------------------------------------------------------------------------------------
def _random_stable(rng, n, ny=3, nu=1):
    A = rng.standard_normal((n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + 0.5) * np.eye(n)
    return A, rng.standard_normal((n, nu)), rng.standard_normal((ny, n)), rng.standard_normal((ny, nu))


def control_response(A, B, C, D, w):
    """python-control's response, reordered to (n_freq, n_out, n_in)."""
    return np.moveaxis(np.asarray(control.ss(A, B, C, D)(1j * w)).reshape(C.shape[0], B.shape[1],
                                                                          w.size), -1, 0)


def test_freqresp_equals_python_control_and_is_batched(omega):
    rng = np.random.default_rng(3)
    systems = [_random_stable(rng, 6, nu=2) for _ in range(4)]
    A, B, C, D = (np.stack([s[k] for s in systems]) for k in range(4))
    H = freqresp(A, B, C, D, omega)
    assert H.shape == (4, omega.size, 3, 2)
    for b, s in enumerate(systems):
        np.testing.assert_allclose(H[b], control_response(*s, omega), rtol=1e-9)
        np.testing.assert_allclose(freqresp(*s, omega), H[b], rtol=1e-12)


def test_schur_engine_equals_direct_solve(omega):
    rng = np.random.default_rng(4)
    A, B, C, D = _random_stable(rng, 7)
    p = np.array([0, 3])
    eng = SchurFrequencyResponse(A, B, C, D, p, omega)
    # a batch whose members differ only in the p-rows/columns
    As, Bs, Cs = [], [], []
    for _ in range(3):
        A1, B1, C1 = A.copy(), B.copy(), C.copy()
        A1[np.ix_(p, p)] += rng.standard_normal((2, 2))
        B1[p] += rng.standard_normal((2, 1))
        C1[:, p] += rng.standard_normal((3, 2))
        As.append(A1), Bs.append(B1), Cs.append(C1)
    As, Bs, Cs = np.stack(As), np.stack(Bs), np.stack(Cs)
    H = eng.evaluate(*eng.blocks(As, Bs, Cs), np.stack([D] * 3))
    for b in range(3):
        ref = np.stack([Cs[b] @ np.linalg.solve(1j * wk * np.eye(7) - As[b], Bs[b]) + D
                        for wk in omega])
        np.testing.assert_allclose(H[b], ref, rtol=1e-10)


def _direct_responses(A, B, C, D, dA, dB, dC, dD, delta, omega):
    """Per parameter set and frequency, one dense solve of the full system."""
    out = []
    for d in delta:
        Ab, Bb, Cb, Db = (m + np.tensordot(d, dm, axes=1) for m, dm in ((A, dA), (B, dB), (C, dC), (D, dD)))
        out.append(np.stack([Cb @ np.linalg.solve(1j * wk * np.eye(A.shape[0]) - Ab, Bb) + Db
                             for wk in omega]))
    return np.stack(out)


@pytest.mark.parametrize("nu", [1, 2])
def test_affine_engine_rational_route_and_residual_plan_equal_direct_solves(omega, nu):
    rng = np.random.default_rng(10 + nu)
    A, B, C, D = _random_stable(rng, 7, nu=nu)
    p, k = np.array([0, 3]), 3
    dA = np.zeros((k, 7, 7))
    dA[:, p[:, None], p[None, :]] = rng.standard_normal((k, 2, 2))
    dB = np.zeros((k, 7, nu))
    dB[:, p] = rng.standard_normal((k, 2, nu))
    # output 2 varies as 0.7 x (row 0 of [A B]), the way a_z follows alpha-dot: no row of its own
    dC, dD = np.zeros((k, 3, 7)), np.zeros((k, 3, nu))
    dC[:, 2], dD[:, 2] = 0.7 * dA[:, 0], 0.7 * dB[:, 0]
    eng = SchurFrequencyResponse(A, B, C, D, p, omega)
    assert eng.set_linear(dA, dB, dC, dD)
    assert eng._linear.rational is not None
    delta = 0.3 * rng.standard_normal((18, k))        # more than one block of the rational route
    ref = _direct_responses(A, B, C, D, dA, dB, dC, dD, delta, omega)
    np.testing.assert_allclose(eng.evaluate_linear(delta), ref, rtol=1e-10)
    np.testing.assert_allclose(eng.evaluate_linear(delta[:1]), ref[:1], rtol=1e-10)
    # weighted residual sums of squares of data on outputs (2, 0), in that order
    rows = [2, 0]
    z = ref[0][:, rows] * (1 + 0.1 * rng.standard_normal((omega.size, 2, nu)))
    w = rng.uniform(0.5, 2.0, z.shape)
    s_ref = np.sum(w * np.abs(z - ref[:, :, rows]) ** 2, axis=(1, 3))
    plan = eng.residual_plan(z, w, rows)
    np.testing.assert_allclose(plan.sumsq(delta), s_ref, rtol=1e-10)
    # an output row with parameter-varying coefficients of its own: the general route, same values
    dC1 = dC.copy()
    dC1[:, 1, p] = rng.standard_normal((k, 2))
    eng1 = SchurFrequencyResponse(A, B, C, D, p, omega)
    assert eng1.set_linear(dA, dB, dC1, dD)
    assert eng1._linear.rational is None and eng1.residual_plan(z, w, rows) is None
    np.testing.assert_allclose(eng1.evaluate_linear(delta),
                               _direct_responses(A, B, C, D, dA, dB, dC1, dD, delta, omega), rtol=1e-10)


@pytest.mark.parametrize("bad", [np.array([]), np.ones((2, 3)), np.array([1.0, np.nan])])
def test_freqresp_rejects_bad_omega(bad):
    A, B, C, D = _random_stable(np.random.default_rng(0), 2)
    with pytest.raises(ValueError, match="omega"):
        freqresp(A, B, C, D, bad)


def test_poles_are_eigenvalues(tiny):
    ss = aeframe.get_model("full", tiny).statespace()
    np.testing.assert_allclose(np.sort_complex(ss.poles()),
                               np.sort_complex(control.poles(control.ss(ss.A, ss.B, ss.C, ss.D))),
                               rtol=1e-10)
    assert ss.n_states == 6
