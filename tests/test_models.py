"""Built-in estimation models against python-control as the oracle.

* every model's frequency response equals python-control's for the same A, B, C, D (single and
  batched parameter sets);
* ``truncated`` equals ``control.modred(full, elastic states of the dropped modes, 'truncate')``;
* ``residualized`` equals ``control.modred(full, eta and etadot of the quasi-static modes, 'matchdc')``;
* analytic sensitivities equal central finite differences of the response.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

import aeframe
from aeframe.core.errors import ParameterError

RTOL = 1e-9

CASES = [("full", {}), ("truncated", {"keep": [1]}), ("truncated", {"keep": [1, 2]}),
         ("truncated", {}), ("residualized", {}), ("residualized", {"keep": [1]}),
         ("residualized", {"keep": [2]}), ("rigid", {})]


def control_response(ss, w):
    """python-control's H(jw) for the same matrices, shaped (n_freq, n_out, n_in)."""
    sys = control.ss(ss.A, ss.B, ss.C, ss.D)
    resp = np.asarray(sys(1j * w)).reshape(ss.C.shape[0], ss.B.shape[1], w.size)
    return np.moveaxis(resp, -1, 0)


def elastic_states(n: int, modes: list[int]) -> list[int]:
    """Indices of eta_i and etadot_i (1-based modes) in [alpha, q, eta_1..n, etadot_1..n]."""
    return sorted([1 + i for i in modes] + [1 + n + i for i in modes])


def assert_close(a, b, rtol=RTOL, what=""):
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * np.max(np.abs(b)), err_msg=what)


@pytest.fixture(params=["tiny", "c2"])
def aircraft(request):
    return request.getfixturevalue(request.param)


@pytest.mark.parametrize("name,opts", CASES)
def test_frequency_response_equals_python_control(name, opts, aircraft, omega):
    model = aeframe.get_model(name, aircraft, **opts)
    ss = model.statespace()
    H = model.frequency_response(omega)
    assert H.shape == (omega.size, 3, 1)
    assert_close(H, control_response(ss, omega))


@pytest.mark.parametrize("name,opts", CASES)
def test_batched_frequency_response_equals_python_control(name, opts, aircraft, omega):
    model = aeframe.get_model(name, aircraft, **opts)
    rng = np.random.default_rng(7)
    theta = model.theta0 * (1 + 0.2 * rng.standard_normal((5, model.theta0.size)))
    H = model.frequency_response(omega, theta)
    assert H.shape == (5, omega.size, 3, 1)
    A, B, C, D = model.statespace_batch(theta)
    for b in range(theta.shape[0]):
        ss = model.statespace(theta[b])
        for m, batch in zip("ABCD", (A, B, C, D), strict=True):
            assert_close(batch[b], getattr(ss, m), rtol=1e-12, what=m)
        assert_close(H[b], control_response(ss, omega), what=f"member {b}")
        assert_close(model.frequency_response(omega, theta[b]), H[b], rtol=1e-12)


def test_batched_response_with_a_freed_modal_parameter(tiny, omega):
    """A non-affine parameter (omega_1 enters squared) goes through the general batch route."""
    model = aeframe.get_model("full", tiny, free=["Cz_alpha", "omega_1", "Ceta_1_alpha"])
    theta = model.theta0 * np.array([[1.0, 1.0, 1.0], [1.1, 0.9, 1.2], [0.8, 1.3, 0.7]])
    H = model.frequency_response(omega, theta)
    for b in range(3):
        assert_close(H[b], control_response(model.statespace(theta[b]), omega))


@pytest.mark.parametrize("keep", [[], [1], [2], [1, 2], [1, 3], [2, 4], [1, 2, 3, 4]])
def test_truncated_equals_modred_truncate(keep, c2, omega):
    n = c2.n_modes
    full = aeframe.get_model("full", c2).statespace()
    elim = elastic_states(n, [m for m in range(1, n + 1) if m not in keep])
    ref = control.modred(control.ss(full.A, full.B, full.C, full.D), elim, "truncate")
    tr = aeframe.get_model("truncated", c2, keep=keep)
    ss = tr.statespace()
    for m in "ABCD":
        assert_close(getattr(ss, m), getattr(ref, m), rtol=1e-12, what=m)
    assert_close(tr.frequency_response(omega), control_response(ref, omega))


MATCHDC_CASES = ([("tiny", k) for k in ([], [1], [2], [1, 2])]
                 + [(ac, k) for ac in ("c2", "c3") for k in ([], [1], [2], [1, 2], [2, 3], [1, 2, 3, 4])])


@pytest.mark.parametrize("which,keep", MATCHDC_CASES)
def test_residualized_equals_modred_matchdc(keep, which, request, omega):
    ac = request.getfixturevalue("tiny") if which == "tiny" else aeframe.load_aircraft(which)
    n = ac.n_modes
    full = aeframe.get_model("full", ac).statespace()
    elim = elastic_states(n, [m for m in range(1, n + 1) if m not in keep])
    ref = control.modred(control.ss(full.A, full.B, full.C, full.D), elim, "matchdc")
    res = aeframe.get_model("residualized", ac, keep=keep)
    ss = res.statespace()
    assert ss.state_names == (["alpha", "q"] + [f"eta_{k}" for k in keep]
                              + [f"etadot_{k}" for k in keep])
    for m in "ABCD":
        assert_close(getattr(ss, m), getattr(ref, m), rtol=1e-10, what=m)
    assert_close(res.frequency_response(omega), control_response(ref, omega))


def test_rigid_is_truncation_of_every_mode(tiny, omega):
    r = aeframe.get_model("rigid", tiny)
    t = aeframe.get_model("truncated", tiny, keep=[])
    assert r.statespace().state_names == ["alpha", "q"]
    assert_close(r.frequency_response(omega), t.frequency_response(omega), rtol=1e-14)


# ---------------------------------------------------------------------------------------------
# sensitivities
# ---------------------------------------------------------------------------------------------
def central_differences(model, omega, theta, rel=1e-6):
    """dH/dtheta by central differences of frequency_response (O(h^2) accurate)."""
    out = []
    for k in range(theta.size):
        h = rel * max(abs(theta[k]), 1.0)
        tp, tm = theta.copy(), theta.copy()
        tp[k] += h
        tm[k] -= h
        out.append((model.frequency_response(omega, tp) - model.frequency_response(omega, tm)) / (2 * h))
    return np.stack(out, axis=-1)


SENS_CASES = [
    ("full", {}, None),
    ("residualized", {}, None),
    ("truncated", {"keep": [2]}, None),
    ("rigid", {}, None),
    ("full", {}, ["Cz_alpha", "omega_1", "Ceta_1_alpha"]),
    ("full", {}, ["zeta_2", "M_1", "Cz_etadot_1", "Ceta_2_eta_1", "Cm_q"]),
    ("residualized", {}, ["Cm_alpha", "omega_1", "Ceta_2_eta_2", "Cz_eta_1"]),
    ("residualized", {"keep": [1]}, ["omega_1", "omega_2", "Ceta_1_q"]),
]


@pytest.mark.parametrize("name,opts,free", SENS_CASES)
def test_sensitivities_equal_central_differences(name, opts, free, tiny, omega):
    model = aeframe.get_model(name, tiny, free=free, **opts)
    theta = model.theta0 * 1.05            # away from the aircraft's values (not a special point)
    H, dH = model.sensitivities(omega, theta)
    assert dH.shape == H.shape + (theta.size,)
    assert_close(H, model.frequency_response(omega, theta), rtol=1e-12)
    fd = central_differences(model, omega, theta)
    for k, n in enumerate(model.free_names):
        assert_close(dH[..., k], fd[..., k], rtol=2e-6, what=n)


def test_batched_sensitivities_equal_single(tiny, omega):
    for free in (None, ["Cz_alpha", "omega_1", "Ceta_1_alpha"]):
        model = aeframe.get_model("full", tiny, free=free)
        theta = model.theta0 * np.array([[1.0], [1.1], [0.9]])
        H, dH = model.sensitivities(omega, theta)
        assert dH.shape == (3, omega.size, 3, 1, theta.shape[1])
        for b in range(3):
            h1, d1 = model.sensitivities(omega, theta[b])
            assert_close(H[b], h1, rtol=1e-12)
            assert_close(dH[b], d1, rtol=1e-10)


# ---------------------------------------------------------------------------------------------
# parameters of the model family
# ---------------------------------------------------------------------------------------------
def test_default_free_parameters_are_the_six_rigid_derivatives(c2):
    for name, opts in CASES:
        m = aeframe.get_model(name, c2, **opts)
        assert m.free_names == list(aeframe.RIGID_DERIVATIVES)
        np.testing.assert_array_equal(m.theta0, [c2.derivatives[k] for k in aeframe.RIGID_DERIVATIVES])
        assert len(set(m.parameters.names)) == len(m.parameters.names)


def test_parameters_reflect_the_partition(tiny):
    full = aeframe.get_model("full", tiny).parameters
    assert {"omega_2", "zeta_2", "Ceta_2_etadot_1", "Cz_etadot_2"} <= set(full.names)
    tr = aeframe.get_model("truncated", tiny, keep=[1]).parameters
    assert "omega_2" not in tr and "Ceta_1_eta_2" not in tr and "omega_1" in tr
    res = aeframe.get_model("residualized", tiny, keep=[1]).parameters
    # mode 2 is quasi-static: no damping and no coefficient of its own rate
    assert "omega_2" in res and "zeta_2" not in res and "Cz_etadot_2" not in res
    assert "Ceta_1_etadot_2" not in res and "Ceta_2_etadot_1" in res
    assert aeframe.get_model("rigid", tiny).parameters.names == list(aeframe.RIGID_DERIVATIVES)


def test_values_override_changes_the_response_like_a_new_aircraft(tiny, tiny_spec, to_toml, omega):
    m = aeframe.get_model("full", tiny, values={"omega_1": 17.0, "Cm_q": -12.0})
    tiny_spec["modes"][0]["omega"] = (17.0, "rad/s")
    tiny_spec["derivatives"]["Cm_q"] = -12.0
    ref = aeframe.get_model("full", aeframe.parse_aircraft(to_toml(tiny_spec)))
    assert_close(m.frequency_response(omega), ref.frequency_response(omega), rtol=1e-13)


def test_response_follows_parameter_edits_made_after_a_call(tiny, omega):
    """The cached linearization notices edits of values and of the free set between calls."""
    m = aeframe.get_model("full", tiny)
    m.frequency_response(omega)
    m.parameters["omega_1"].value = 17.0          # fixed parameter, edited in place
    m.parameters["Cm_q"].value = -12.0            # free parameter: the linearization point moves
    assert_close(m.frequency_response(omega), control_response(m.statespace(), omega))
    ref = aeframe.get_model("full", tiny, values={"omega_1": 17.0, "Cm_q": -12.0})
    assert_close(m.frequency_response(omega), ref.frequency_response(omega), rtol=1e-13)
    m.fix(["Cz_alpha"])
    theta = m.theta0 * 1.1
    assert m.frequency_response(omega, theta[None]).shape == (1, omega.size, 3, 1)
    assert_close(m.frequency_response(omega, theta), control_response(m.statespace(theta), omega))


@pytest.mark.parametrize("opts,field", [
    ({"free": ["omega_3"]}, "omega_3"),                        # tiny has two modes
    ({"free": ["Cz_alfa"]}, "Cz_alfa"),
    ({"fixed": ["nope"]}, "nope"),
    ({"values": {"zeta_1": 1.5}}, "zeta_1"),                   # outside [0, 1]
    ({"bounds": {"Cz_alpha": (0.0, 1.0)}}, "Cz_alpha"),        # value outside the new bounds
])
def test_bad_model_options_name_the_parameter(opts, field, tiny):
    with pytest.raises(ParameterError, match=field):
        aeframe.get_model("full", tiny, **opts)


@pytest.mark.parametrize("name,opts,field", [
    ("truncated", {"keep": [3]}, "dynamic"),
    ("truncated", {"keep": [0]}, "dynamic"),
    ("truncated", {"keep": [1, 1]}, "dynamic"),
    ("truncated", {"keep": ["x"]}, "dynamic"),
    ("residualized", {"keep": [5]}, "dynamic"),
])
def test_bad_mode_numbers(name, opts, field, tiny):
    with pytest.raises(ParameterError, match=field):
        aeframe.get_model(name, tiny, **opts)


def test_wrong_theta_shape_is_a_parameter_error(tiny, omega):
    m = aeframe.get_model("full", tiny)
    with pytest.raises(ParameterError, match="theta"):
        m.frequency_response(omega, np.ones(5))
    with pytest.raises(ParameterError, match="theta"):
        m.statespace(np.ones((2, 6)))


def test_unknown_model_option_lists_valid_options(tiny):
    with pytest.raises(aeframe.InputError, match="valid options"):
        aeframe.get_model("full", tiny, kep=[1])
