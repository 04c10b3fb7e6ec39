"""Non-affine (modal) parameters on the batched route (issue 11): batched assembly against the
scalar one, responses against python-control, sensitivities against the closed-form derivative of
C (sI - A)^-1 B + D, and the batched elimination against LAPACK."""

from __future__ import annotations

import control
import numpy as np
import pytest

import aeframe
from aeframe.lti import engine as eng_mod

OMEGA = np.logspace(-1, 2, 60)
MODAL = [f"omega_{i}" for i in range(1, 5)] + [f"zeta_{i}" for i in range(1, 5)]


def control_response(ss, omega=OMEGA):
    r = control.StateSpace(ss.A, ss.B, ss.C, ss.D).frequency_response(omega)
    ny, nu = ss.C.shape[0], ss.B.shape[1]
    return np.moveaxis(np.asarray(r.complex).reshape(ny, nu, omega.size), -1, 0)


def scatter(model, n, spread, seed):
    rng = np.random.default_rng(seed)
    th = model.theta0 * (1.0 + spread * rng.standard_normal((n, model.theta0.size)))
    lo, hi = model.parameters.bounds
    return np.clip(th, lo + 1e-6, hi - 1e-6)


MODELS = [
    ("full", dict(free=MODAL)),
    ("full", dict(free=["omega_1", "zeta_2", "M_3", "Ceta_1_eta_2", "Cz_alpha", "Cz_eta_4"])),
    ("truncated", dict(modes=[1, 2], free=["omega_1", "omega_2", "zeta_1", "Ceta_2_alpha"])),
    ("residualized", dict(dynamic=[1, 2], residualized=[3, 4],
                          free=["omega_1", "zeta_1", "omega_3", "M_4", "Cm_alpha"])),
]


def _model(name, kw):
    kw = dict(kw)
    if name == "residualized":
        return aeframe.ModalModel("c2", **kw)
    if name == "truncated":
        return aeframe.ModalModel("c2", dynamic=kw.pop("modes"), **kw)
    return aeframe.get_model(name, "c2", **kw)


@pytest.mark.parametrize("name,kw", MODELS)
def test_batched_assembly_is_the_scalar_assembly(name, kw):
    model = _model(name, kw)
    th = scatter(model, 7, 0.1, 1)
    A, B, C, D = model.statespace_batch(th)
    for b in range(th.shape[0]):
        ss = model.statespace(th[b])
        for got, ref in zip((A[b], B[b], C[b], D[b]), (ss.A, ss.B, ss.C, ss.D), strict=True):
            np.testing.assert_array_equal(got, ref)     # the same arithmetic: bit for bit


@pytest.mark.parametrize("name,kw", MODELS)
def test_non_affine_batch_matches_python_control(name, kw):
    model = _model(name, kw)
    assert not model._linearization().affine
    th = scatter(model, 9, 0.1, 2)
    H = model.frequency_response(OMEGA, th)
    for b in range(th.shape[0]):
        ref = control_response(model.statespace(th[b]))
        assert np.max(np.abs(H[b] - ref) / np.abs(ref)) < 1e-10
    H1 = model.frequency_response(OMEGA, th[3])            # one set: the same route
    np.testing.assert_allclose(H1, H[3], rtol=1e-13)


@pytest.mark.parametrize("name,kw", [MODELS[1], MODELS[0]])
def test_modal_sensitivities_match_the_closed_form_derivative(name, kw):
    model = _model(name, kw)
    th = scatter(model, 5, 0.1, 3)
    H, dH = model.sensitivities(OMEGA, th)
    assert dH.shape == H.shape + (th.shape[1],)
    # the values came from a real assembly: the engine's fixed rows match exactly, no fallback
    assert "_all_rows" not in model._engine(OMEGA)[1].__dict__
    s = 1j * OMEGA[:, None, None]
    for b in range(th.shape[0]):
        ss = model.statespace(th[b])
        model.parameters.set_values(dict(zip(model.free_names, th[b], strict=True)))
        dA, dB, dC, dD = model.statespace_jacobian()
        Minv = np.linalg.inv(s * np.eye(ss.A.shape[0]) - ss.A)      # (nf, n, n)
        X = Minv @ ss.B
        for k in range(th.shape[1]):
            # d/dk [C (sI - A)^-1 B + D] = dC X + C M^-1 (dA X + dB) + dD
            ref = dC[k] @ X + ss.C @ Minv @ (dA[k] @ X + dB[k]) + dD[k]
            scale = np.max(np.abs(ref))
            assert np.max(np.abs(dH[b, ..., k] - ref)) < 1e-10 * scale, model.free_names[k]
    model.parameters.set_values(dict(zip(model.free_names, model.theta0, strict=True)))


def test_pivoting_route_gives_the_same_responses(monkeypatch):
    model = _model(*MODELS[0])
    th = scatter(model, 6, 0.3, 4)
    H = model.frequency_response(OMEGA, th)
    monkeypatch.setattr(eng_mod, "NOPIVOT_MAX_MULTIPLIER", 0.0)   # every batch falls back
    Hp = model.frequency_response(OMEGA, th)
    for b in range(th.shape[0]):
        ref = control_response(model.statespace(th[b]))
        assert np.max(np.abs(Hp[b] - ref) / np.abs(ref)) < 1e-10
    np.testing.assert_allclose(Hp, H, rtol=1e-11)


def test_solve_stack_against_lapack():
    rng = np.random.default_rng(5)
    p, m, b, nf = 5, 2, 3, 7
    M = rng.standard_normal((b, nf, p, p)) + 1j * rng.standard_normal((b, nf, p, p))
    M[..., 0, 0] = 0.0                               # needs a row exchange at the first step
    R = rng.standard_normal((b, nf, p, m)) + 1j * rng.standard_normal((b, nf, p, m))
    ref = np.linalg.solve(M, R)
    aug = np.moveaxis(np.concatenate([M, R], axis=-1), (-2, -1), (0, 1)).copy()
    tmp = np.empty((b, nf), complex)
    assert eng_mod._solve_stack(aug.copy(), p, tmp) is None     # a zero pivot: refused
    X = eng_mod._solve_stack(aug, p, tmp, pivot=True)
    np.testing.assert_allclose(np.moveaxis(X, (0, 1), (-2, -1)), ref, rtol=1e-12, atol=1e-12)


def test_batch_changing_fixed_rows_falls_back_to_all_states():
    model = _model(*MODELS[0])
    omega = OMEGA
    _, eng = model._engine(omega)
    assert eng.row_partition and eng.e.size
    th = scatter(model, 4, 0.1, 6)
    A, B, C, D = model.statespace_batch(th)
    A = A.copy()
    A[1, eng.e[0], eng.e[1]] += 0.5                # a "fixed" row changes in one set
    H = eng.evaluate_varying(A, B, C, D)
    for b in range(4):
        ref = control_response(aeframe.StateSpace(A[b], B[b], C[b], D[b]))
        assert np.max(np.abs(H[b] - ref) / np.abs(ref)) < 1e-10


# -- the multi-affine (monomial) route: modal parameters change a few entries of a few rows -------
GRID = np.logspace(-1, 2, 200)
MONOMIAL_MODELS = [
    ("full", dict(free=MODAL)),                                               # 3**4 = 81 monomials
    ("truncated", dict(modes=[1, 2], free=["omega_1", "zeta_1", "omega_2", "zeta_2"])),
    ("residualized", dict(dynamic=[1, 2], residualized=[3, 4],
                          free=["omega_1", "zeta_1", "omega_2", "zeta_2"])),
    # an entry of B (Ceta_1_delta) and a whole row scaled (M_2) beside omega_1, zeta_3
    ("full", dict(free=["omega_1", "Ceta_1_delta", "M_2", "zeta_3"])),
]


def _plans(model, omega):
    return model._engine(omega)[1].__dict__.get("_multiaffine_plans", [])


def _wide_draws(model, n, seed):
    """omega_i x U(0.5, 2), zeta_i ~ U(0.002, 0.6), anything else x U(0.7, 1.3)."""
    rng = np.random.default_rng(seed)
    th = model.theta0 * np.ones((n, 1))
    for k, name in enumerate(model.free_names):
        if name.startswith("omega_"):
            th[:, k] *= rng.uniform(0.5, 2.0, n)
        elif name.startswith("zeta_"):
            th[:, k] = rng.uniform(0.002, 0.6, n)
        else:
            th[:, k] *= rng.uniform(0.7, 1.3, n)
    return th


@pytest.mark.parametrize("name,kw", MONOMIAL_MODELS)
def test_random_modal_batches_on_the_monomial_route_match_python_control(name, kw):
    model = _model(name, kw)
    th = _wide_draws(model, 16, 11)
    H = model.frequency_response(GRID, th)
    assert _plans(model, GRID), "the batch should take the monomial route"
    for b in range(th.shape[0]):
        ref = control_response(model.statespace(th[b]), GRID)
        assert np.max(np.abs(H[b] - ref) / np.abs(ref)) < 1e-10
    # a single set and a small-spread batch (the benchmark's 5 %) on the same plan
    H1 = model.frequency_response(GRID, th[5])
    np.testing.assert_allclose(H1, H[5], rtol=1e-12)
    th5 = model.theta0 * (1.0 + 0.05 * np.random.default_rng(12).standard_normal((8, th.shape[1])))
    H5 = model.frequency_response(GRID, th5)
    for b in range(th5.shape[0]):
        ref = control_response(model.statespace(th5[b]), GRID)
        assert np.max(np.abs(H5[b] - ref) / np.abs(ref)) < 1e-10


@pytest.mark.parametrize("name,kw", MONOMIAL_MODELS[:3])
def test_monomial_route_at_the_resonances_of_every_set(name, kw):
    """The grid holds every set's damped natural frequencies (lightly damped: zeta down to 0.002):
    each set is evaluated right at its own resonance peaks and at the others'."""
    model = _model(name, kw)
    th = _wide_draws(model, 8, 13)
    for k, n in enumerate(model.free_names):
        if n.startswith("zeta_"):
            th[:, k] = np.random.default_rng(14).uniform(0.002, 0.03, th.shape[0])
    poles = [np.linalg.eigvals(model.statespace(t).A) for t in th]
    omega = np.unique(np.concatenate([np.abs(p.imag[p.imag > 0]) for p in poles]))
    H = model.frequency_response(omega, th)
    assert _plans(model, omega)
    for b in range(th.shape[0]):
        ref = control_response(model.statespace(th[b]), omega)
        assert np.max(np.abs(H[b] - ref) / np.abs(ref)) < 1e-10


def test_badly_conditioned_batches_fall_back_to_elimination(monkeypatch):
    model = _model(*MONOMIAL_MODELS[0])
    th = _wide_draws(model, 6, 15)
    H = model.frequency_response(GRID, th)
    _, eng = model._engine(GRID)
    calls = []
    original = eng._row_schur
    monkeypatch.setattr(eng, "_row_schur", lambda *a, **k: calls.append(1) or original(*a, **k))
    monkeypatch.setattr(eng, "MULTIAFFINE_MAX_CONDITION", 1.0)     # nothing is that well scaled
    He = model.frequency_response(GRID, th)
    assert calls, "the elimination should have run"
    for b in range(th.shape[0]):
        ref = control_response(model.statespace(th[b]), GRID)
        assert np.max(np.abs(He[b] - ref) / np.abs(ref)) < 1e-10
    np.testing.assert_allclose(He, H, rtol=1e-10)


def test_multiaffine_engine_on_random_systems_against_dense_solves():
    """The engine alone (no aircraft): random stable systems whose rows 3 and 5 change in some
    entries of A and B per set, against C (sI - A)^-1 B + D by dense solves."""
    rng = np.random.default_rng(16)
    n, nu, ny, b = 7, 2, 3, 5
    A0 = rng.standard_normal((n, n)) - 4.0 * np.eye(n)
    B0, C0, D0 = rng.standard_normal((n, nu)), rng.standard_normal((ny, n)), rng.standard_normal((ny, nu))
    omega = np.logspace(-1, 1.5, 40)
    eng = eng_mod.SchurFrequencyResponse(A0, B0, C0, D0, [3, 5], omega, row_partition=True)
    A = np.repeat(A0[None], b, axis=0)
    B = np.repeat(B0[None], b, axis=0)
    A[:, 3, [0, 3, 6]] += 0.5 * rng.standard_normal((b, 3))
    A[:, 5, [5]] += 0.5 * rng.standard_normal((b, 1))
    B[:, 5, 1] += rng.standard_normal(b)
    C = np.repeat(C0[None], b, axis=0)
    D = np.repeat(D0[None], b, axis=0)
    H = eng.evaluate_varying(A, B, C, D)
    assert eng._multiaffine_plans[0].n_monomials == 4 * 3
    s = 1j * omega[:, None, None]
    for k in range(b):
        ref = C0 @ np.linalg.solve(s * np.eye(n) - A[k], B[k]) + D0
        np.testing.assert_allclose(H[k], ref, rtol=1e-11, atol=0)
    # C changed in one set: the monomial route does not apply, the elimination answers
    C[2, 0, 1] += 0.3
    H2 = eng.evaluate_varying(A, B, C, D)
    ref = C[2] @ np.linalg.solve(s * np.eye(n) - A[2], B[2]) + D0
    np.testing.assert_allclose(H2[2], ref, rtol=1e-11, atol=0)


# -- per-fit overhead: parse once, linearize once per model --------------------------------------
def test_linearization_by_one_batched_call_equals_step_by_step_complex_step():
    model = _model(*MODELS[3])
    lin = model._linearization()
    vec = model.parameters.full_vector()
    for k, i in enumerate(model.parameters.free_index):
        v = vec.astype(complex)
        v[i] += 1e-30j
        ss = model.assemble(model._values(v))          # the scalar assembly, one step
        for got, m in zip((lin.dA, lin.dB, lin.dC, lin.dD), "ABCD", strict=True):
            np.testing.assert_array_equal(got[k], np.imag(getattr(ss, m)) / 1e-30)


def test_equal_model_instances_share_one_linearization_and_others_do_not():
    a = aeframe.get_model("full", "c2")
    b = aeframe.get_model("full", "c2")
    assert a._linearization() is b._linearization()
    c = aeframe.get_model("full", "c2", values={"Cz_alpha": -3.0})
    d = aeframe.get_model("truncated", "c2", keep=[1, 2])
    e = aeframe.get_model("full", "c2", bounds={"Cz_alpha": (-4.0, -2.0)})
    f = aeframe.get_model("full", aeframe.load_aircraft("c2").with_frequency_scale(0.8))
    g = aeframe.get_model("full", "c2", free=["Cz_alpha", "omega_1"])
    lins = [m._linearization() for m in (a, c, d, e, f, g)]
    assert len({id(x) for x in lins}) == len(lins)
    # the shared linearization is the one a fresh computation gives
    aeframe.core.model._SHARED_LINEARIZATIONS.clear()
    fresh = aeframe.get_model("full", "c2")._linearization()
    np.testing.assert_array_equal(fresh.dA, lins[0].dA)
    np.testing.assert_array_equal(fresh.ss0.A, lins[0].ss0.A)


def test_aircraft_parse_cache_follows_content_and_hands_out_copies(tmp_path):
    text = (aeframe.load_aircraft.__globals__["resources"].files("aeframe")
            .joinpath("data", "c2.toml").read_text("utf-8"))
    path = tmp_path / "ac.toml"
    path.write_text(text, encoding="utf-8")
    first = aeframe.load_aircraft(path)
    first.modes[0].omega = 1.0                       # editing one copy ...
    second = aeframe.load_aircraft(path)
    assert second.modes[0].omega != 1.0              # ... changes no other
    assert second.modes[0].omega == aeframe.load_aircraft("c2").modes[0].omega
    path.write_text(text.replace('name = "', 'name = "edited ', 1), encoding="utf-8")
    assert aeframe.load_aircraft(path).name.startswith("edited ")
