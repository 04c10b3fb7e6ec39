"""``nonlinear-flexible`` (issue 22 item 4): the nonlinear longitudinal rigid body with the
aircraft file's linear elastic modes in mean axes.

References: the linear ``full`` / ``truncated`` models' state space (``rigid_body=
"longitudinal"``) of the same aircraft, against the model's Jacobians at the trim taken here by
complex step (plain numpy in this file, not the model's ``jacobian``); closed forms of the thrust
column; a plain RK4 loop of the linear model's ``A, B, C, D`` written here; td-mle on records
simulated with known truth (fixed seeds).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

import aeframe
from aeframe.aero.aircraft import Sensor, load_aircraft
from aeframe.aero.equations import equivalent_derivatives
from aeframe.aero.modal import ModalModel
from aeframe.core.errors import EstimationWarning
from aeframe.core.registry import REGISTRY
from aeframe.signals.nonlinear import NonlinearSimulator
from aeframe.testing import check_model

DT = 0.02


def _aircraft():
    """C2 with a trim that exercises every term: angle of attack, climb, thrust (inclined), the
    longitudinal option's X-force and speed derivatives, one sensor of each kind."""
    ac = load_aircraft("c2")
    qs = ac.dynamic_pressure * ac.wing_area
    d = dict(ac.derivatives, Cx_alpha=0.3, Cx_delta=-0.05, Cx_V=-0.04, Cz_V=-0.2, Cm_V=0.03)
    sensors = [
        Sensor("nose", "accelerometer", 12.0, np.array([0.5, -0.2, 0.1, 0.3]),
               np.array([0.02, 0.01, -0.03, 0.01])),
        Sensor("boom", "vane", 15.0, np.array([0.4, 0.1, -0.2, 0.3]),
               np.array([0.05, -0.02, 0.01, 0.04])),
        Sensor("tail", "gyro", -20.0, np.array([0.4, 0.1, -0.2, 0.3]),
               np.array([0.05, -0.02, 0.01, 0.04]))]
    return dataclasses.replace(ac, name="C2 (trimmed in a climb)", derivatives=d,
                               angle_of_attack=0.06, flight_path_angle=0.03, thrust=0.05 * qs,
                               thrust_incidence=0.02, sensors=sensors)


def _complex_step(fun, z0):
    cols = []
    for j in range(z0.size):
        z = z0.astype(complex)
        z[j] += 1e-30j
        cols.append(np.imag(fun(z)) / 1e-30)
    return np.stack(cols, axis=-1)


def _linearize(m, x0=None, u0=None):
    """A, B, C, D of the nonlinear model at (x0, u0) by complex step on f and h."""
    x0 = m.default_state() if x0 is None else x0
    u0 = np.zeros(len(m.input_names)) if u0 is None else u0
    p = m.values()
    xc, uc = x0[None].astype(complex), u0[None].astype(complex)
    return (_complex_step(lambda x: m.f(x[None], uc, p, 0.0)[0], x0),
            _complex_step(lambda u: m.f(xc, u[None], p, 0.0)[0], u0),
            _complex_step(lambda x: m.h(x[None], uc, p, 0.0)[0], x0),
            _complex_step(lambda u: m.h(xc, u[None], p, 0.0)[0], u0))


def _linear_in_nonlinear_order(lin, nl):
    """The linear model's A, B, C, D with states and outputs in the nonlinear model's order."""
    ss = lin.statespace()
    si = [ss.state_names.index(s) for s in nl.state_names]
    oi = [ss.output_names.index(o) for o in nl.output_names]
    return ss.A[np.ix_(si, si)], ss.B[si], ss.C[np.ix_(oi, si)], ss.D[oi]


def _close(a, b, rtol=1e-12):
    assert a.shape == b.shape
    assert np.abs(a - b).max() <= rtol * np.abs(b).max(), np.abs(a - b).max()


# -- the plugin --------------------------------------------------------------------------------
@pytest.mark.parametrize("aircraft", ["c2", "flexwing"])
def test_builtin_model_passes_the_conformance_suite(aircraft):
    check_model("nonlinear-flexible", aircraft)
    rows = {(r.kind, r.name): r for r in REGISTRY.plugins()}
    assert rows[("model", "nonlinear-flexible")].status == "ok"


def test_names_defaults_and_named_errors():
    m = aeframe.get_model("nonlinear-flexible", "flexwing")
    assert m.state_names == ["V", "alpha", "theta", "q", "eta_1", "eta_2", "etadot_1",
                             "etadot_2"]
    assert m.input_names == ["bf", "wf_in", "wf_out", "thrust"]
    assert m.output_names[7:] == ["a_z@tip_fwd", "a_z@tip_aft"]
    assert "Cm_wf_out" in m.free_names and "CD_bf" not in m.free_names
    assert "omega_1" in m.parameters.names and "omega_1" not in m.free_names
    assert m.parameters["zeta_1"].upper == 1.0
    m3 = aeframe.get_model("nonlinear-flexible", "c2", modes=[3], free=["Cm_q", "omega_3"])
    assert m3.state_names[4:] == ["eta_3", "etadot_3"] and "omega_1" not in m3.parameters.names
    assert m3.free_names == ["Cm_q", "omega_3"]
    with pytest.raises(aeframe.ParameterError, match="thrust"):
        aeframe.get_model("nonlinear-flexible", "c2", thrust="idle")
    with pytest.raises(aeframe.ParameterError, match="modes"):
        aeframe.get_model("nonlinear-flexible", "c2", modes=[5])
    with pytest.raises(aeframe.ParameterError, match="omega_9"):
        aeframe.get_model("nonlinear-flexible", "c2", free=["omega_9"])


# -- the linearization is the linear model -----------------------------------------------------
LINEAR_VALUES = {"omega_2": 14.2, "zeta_3": 0.035, "Ceta_2_alpha": 5.3, "Cz_eta_1": -1.9,
                 "Cm_etadot_4": -0.08, "Ceta_1_eta_2": 0.05, "M_4": 4.0e4}


@pytest.mark.parametrize("case", ["c2-climb", "c2-climb-values", "flexwing"])
def test_linearization_about_trim_is_the_linear_full_model(case):
    """A, B, C, D of nonlinear-flexible at the aircraft file's trim equal the linear ``full``
    model's (``rigid_body="longitudinal"``) to rounding: every state, input and output,
    sensors of each kind, elastic quantities given as values."""
    ac = load_aircraft("flexwing") if case == "flexwing" else _aircraft()
    values = LINEAR_VALUES if case.endswith("values") else {}
    lin = aeframe.get_model("full", ac, rigid_body="longitudinal", values=values)
    nl = aeframe.get_model("nonlinear-flexible", ac, thrust="constant", values=values)
    assert np.abs(nl.f(nl.default_state()[None], np.zeros((1, len(nl.input_names))),
                       nl.values(), 0.0)).max() < 1e-12          # the file's trim is steady
    for got, want in zip(_linearize(nl), _linear_in_nonlinear_order(lin, nl), strict=True):
        _close(got, want)


def test_dropped_modes_and_the_measured_thrust_column():
    """modes=[1, 3] linearizes to the linear ``truncated`` model keeping modes 1 and 3; with
    the thrust measured, its column is the closed form (cos(alpha0 + sigma)/m, ...)."""
    ac = _aircraft()
    lin = aeframe.get_model("truncated", ac, keep=[1, 3], rigid_body="longitudinal")
    nl = aeframe.get_model("nonlinear-flexible", ac, modes=[1, 3])
    u0 = np.array([0.0, ac.thrust])
    A, B, C, D = _linearize(nl, u0=u0)
    A0, B0, C0, D0 = _linear_in_nonlinear_order(lin, nl)
    _close(A, A0)
    _close(C, C0)
    _close(B[:, :1], B0)
    _close(D[:, :1], D0)
    s = ac.angle_of_attack + ac.thrust_incidence
    col = np.zeros(len(nl.state_names))
    col[[0, 1, 3]] = (np.cos(s) / ac.mass, -np.sin(s) / (ac.mass * ac.airspeed),
                      ac.thrust_moment_arm / ac.pitch_inertia)
    _close(B[:, 1], col)
    g = ac.gravity * ac.mass
    assert D[5, 1] == pytest.approx(np.cos(ac.thrust_incidence) / g, rel=1e-12)   # a_x
    assert D[6, 1] == pytest.approx(-np.sin(ac.thrust_incidence) / g, rel=1e-12)  # a_z


def test_a_thrust_moment_is_what_the_linear_model_omits():
    """With a thrust moment arm the aerodynamic moment at trim balances the thrust's; the
    linear model leaves out its speed dependence: the q' row's V entry differs by exactly
    2 k_m C_m,trim / V0 and nothing else does."""
    ac = dataclasses.replace(_aircraft(), thrust_moment_arm=0.5)
    nl = aeframe.get_model("nonlinear-flexible", ac, thrust="constant")
    A = _linearize(nl)[0]
    A0 = _linear_in_nonlinear_order(aeframe.get_model("full", ac, rigid_body="longitudinal"),
                                    nl)[0]
    qsc = ac.dynamic_pressure * ac.wing_area * ac.chord
    want = np.zeros_like(A)
    want[3, 0] = 2 * (qsc / ac.pitch_inertia) * (-0.5 * ac.thrust / qsc) / ac.airspeed
    assert np.abs(A - A0 - want).max() < 1e-12 * np.abs(A0).max()
    assert want[3, 0] != 0.0


def test_an_aircraft_without_modes_is_nonlinear_longitudinal():
    """HFB-320 (rigid): the same f and h as nonlinear-longitudinal at the same coefficients
    (its reference speed the file's airspeed) at random states and inputs."""
    path = "examples/aircraft/hfb320.toml"
    a = aeframe.get_model("nonlinear-longitudinal", path)
    b = aeframe.get_model("nonlinear-flexible", path)
    rng = np.random.default_rng(4)
    coef = a.theta0 * (1 + 0.2 * rng.uniform(-1, 1, a.theta0.size))
    vals = dict(zip(a.free_names, coef, strict=True))
    b.parameters.set_values({**vals, "CL_q": 0.0, "CL_delta": 0.0, "CD_delta": 0.0})
    x = a.default_state() + np.array([5.0, 0.1, 0.2, 0.3]) * rng.uniform(-1, 1, (6, 4))
    u = np.array([0.05, 1.2e4]) * rng.uniform(0.5, 1.5, (6, 2))
    for fn in ("f", "h"):
        _close(getattr(b, fn)(x, u, b.values(), 0.0),
               getattr(a, fn)(x, u, a.values(coef), 0.0))


# -- large amplitude ---------------------------------------------------------------------------
def _pattern(t):
    """3-2-1-1 of unit amplitude, starting at 1 s."""
    u = np.zeros_like(t)
    for a, b, s in ((1.0, 4.0, 1.0), (4.0, 6.0, -1.0), (6.0, 7.0, 1.0), (7.0, 8.0, -1.0)):
        u[(t >= a) & (t < b)] = s
    return u


def _linear_rk4(A, B, C, D, u, dt):
    """The linear model by the same fixed-step RK4 (inputs held), a plain loop."""
    x, ys = np.zeros(A.shape[0]), []
    for uk in u:
        ys.append(C @ x + D @ uk)

        def f(x, uk=uk):
            return A @ x + B @ uk

        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + f(x + dt * k3))
    return np.array(ys)


def test_large_amplitude_response_departs_from_the_linear_one_quadratically():
    """Elevator 3-2-1-1: the nonlinear response minus the trim is the linear model's plus a
    second-order part (doubling the amplitude quadruples the difference, to 1 %); small at
    0.3 deg of angle of attack, large (per cent) at ±5 deg, most in a_x (lift tilted with
    the angle of attack)."""
    ac = _aircraft()
    nl = aeframe.get_model("nonlinear-flexible", ac, thrust="constant")
    lin = aeframe.get_model("full", ac, rigid_body="longitudinal")
    A, B, C, D = _linear_in_nonlinear_order(lin, nl)
    t = np.arange(0.0, 10.0, DT)
    x0 = nl.default_state()
    y_trim = nl.h(x0[None], np.zeros((1, 1)), nl.values(), 0.0)[0]
    diff, rel = {}, {}
    for eps in (0.0025, 0.005, 0.04):
        u = (eps * _pattern(t))[:, None]
        y = NonlinearSimulator(nl, u, DT).simulate(None, x0) - y_trim
        yl = _linear_rk4(A, B, C, D, u, DT)
        diff[eps] = np.abs(y - yl).max(axis=0)
        rel[eps] = diff[eps] / np.abs(yl).max(axis=0)
    ratio = diff[0.005] / diff[0.0025]
    assert np.all(np.abs(ratio - 4.0) < 0.04), ratio
    assert rel[0.0025].max() < 0.05 and np.median(rel[0.0025]) < 0.005
    out = nl.output_names
    assert rel[0.04][out.index("alpha")] > 0.02
    assert rel[0.04][out.index("a_x")] == rel[0.04].max() > 0.3


# -- td-mle on a large-amplitude record -----------------------------------------------------------
FIT_FREE = ["CD0", "CD_alpha", "CL0", "CL_alpha", "CL_delta", "Cm0", "Cm_alpha", "Cm_q",
            "Cm_delta", "omega_1", "zeta_1"]


def _record(m, truth, seed, eps=0.04, duration=15.0):
    """A large-amplitude (±5 deg angle of attack) record of the model at ``truth``, white
    noise of 2 % of each output's standard deviation, x0 declared (the trim)."""
    t = np.arange(0.0, duration, DT)
    u = (eps * _pattern(t))[:, None]
    x0 = m.default_state()
    y = NonlinearSimulator(m, u, DT).simulate(truth, x0)
    sigma = 0.02 * np.std(y, axis=0)
    z = y + sigma * np.random.default_rng(seed).standard_normal(y.shape)
    return aeframe.TimeSeriesData(t, u, z, ["delta"], m.output_names, metadata={
        "source": f"simulated nonlinear-flexible (seed {seed})", "input_hold": "zoh",
        "initial_state": x0.tolist()}), sigma


def _fit(ac, data, start, free=FIT_FREE, **options):
    m = aeframe.get_model("nonlinear-flexible", ac, thrust="constant", free=free,
                          values=dict(zip(free, start, strict=True)), **options)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)
        return aeframe.get_estimator("td-mle", estimate_bias=False, covariance="white"
                                     ).fit(m, data)


def test_td_mle_fits_a_large_amplitude_flexible_record():
    """The rigid-body coefficients and mode 1's frequency and damping from 10 % off: the truth
    within 2 standard errors (seed 1, the first tried: the largest miss 1.5), the noise
    levels recovered."""
    ac = _aircraft()
    m = aeframe.get_model("nonlinear-flexible", ac, thrust="constant", free=FIT_FREE)
    truth = m.theta0.copy()
    data, sigma = _record(m, truth, seed=1)
    start = truth * (1 + 0.1 * np.random.default_rng(1).uniform(-1, 1, truth.size))
    res = _fit(ac, data, start)
    assert res.converged
    est = np.array([res.estimates[n] for n in FIT_FREE])
    std = np.array([res.std[n] for n in FIT_FREE])
    z = (est - truth) / std
    assert np.abs(z).max() < 2.0, dict(zip(FIT_FREE, z.round(2), strict=True))
    assert np.allclose(np.sqrt(res.info["noise_variance"]), sigma, rtol=0.1)


@pytest.mark.slow
def test_coverage_on_large_amplitude_flexible_records():
    """100 records (seeds 100..199), each fitted from the truth: the white-noise 95 % intervals
    cover the truth 88-99 % of the time for every coefficient (the done-when's criterion at a
    count where a calibrated interval meets it with probability ~0.93; at 30 replicates it
    cannot be met reliably, docs/nonlinear_models.md). Measured: 91-98 of 100, pooled 95.0 %;
    the first 30 give 24-30 of 30 (CL0 24)."""
    ac = _aircraft()
    m = aeframe.get_model("nonlinear-flexible", ac, thrust="constant", free=FIT_FREE)
    truth = m.theta0.copy()
    hits = np.zeros(truth.size, int)
    for seed in range(100, 200):
        data, _ = _record(m, truth, seed)
        res = _fit(ac, data, truth)
        assert res.converged
        est = np.array([res.estimates[n] for n in FIT_FREE])
        std = np.array([res.std[n] for n in FIT_FREE])
        hits += np.abs(est - truth) <= 1.96 * std
    text = dict(zip(FIT_FREE, hits.tolist(), strict=True))
    assert 88 <= hits.min() and hits.max() <= 99, text
    assert 0.93 <= hits.sum() / hits.size / 100 <= 0.97, text


# -- residualized (quasi-static) modes ---------------------------------------------------------
#: elastic quantities exercising every term of the quasi-static solve: the residualized modes'
#: coupling among themselves and with a dynamic mode's coordinate and rate, a dynamic mode's
#: row on a residualized coordinate
RESID_VALUES = {"Ceta_3_eta_4": 0.6, "Ceta_4_eta_3": -0.4, "Ceta_3_eta_3": 0.3,
                "Ceta_4_eta_1": 0.2, "Ceta_3_etadot_1": -0.15, "Ceta_1_eta_3": 0.25,
                "Cz_eta_4": -1.2, "omega_4": 19.0, "M_3": 3.0e4, "Ceta_4_q": 4.0}


@pytest.mark.parametrize("case", ["c2-34", "c2-34-values", "c2-1-34", "c2-all", "c2-23-1",
                                  "flexwing-2", "flexwing-all"])
def test_linearization_about_trim_is_the_linear_residualized_model(case):
    """With ``residualized=`` A, B, C, D at the trim equal the linear residualized model's
    (``rigid_body="longitudinal"``, the same modes dynamic, residualized and dropped) to
    rounding: the linear model folds the modes into its coefficient matrix once (Eq. 4,
    itself tested against python-control's modred matchdc), the nonlinear one solves Eq. (3)
    at every point."""
    name, spec = case.split("-", 1)
    ac = load_aircraft("flexwing") if name == "flexwing" else _aircraft()
    values = RESID_VALUES if spec.endswith("values") else {}
    dyn, res = {"34": (None, [3, 4]), "34-values": (None, [3, 4]), "1-34": ([1], [3, 4]),
                "all": ([], list(range(1, ac.n_modes + 1))), "23-1": ([2, 3], [1]),
                "2": (None, [2])}[spec]
    nl = aeframe.get_model("nonlinear-flexible", ac, modes=dyn, residualized=res,
                           thrust="constant", values=values)
    dynamic = [k + 1 for k in nl.modes]
    if dyn is None or len(dynamic) + len(res) == ac.n_modes:    # the registered linear model
        lin = aeframe.get_model("residualized", ac, keep=dynamic, rigid_body="longitudinal",
                                values=values)
    else:                                                   # some modes dropped too
        lin = ModalModel(ac, dynamic=dynamic, residualized=res, rigid_body="longitudinal",
                         values=values)
    assert nl.state_names[4:] == [f"eta_{k}" for k in dynamic] + [f"etadot_{k}" for k in dynamic]
    for got, want in zip(_linearize(nl), _linear_in_nonlinear_order(lin, nl), strict=True):
        _close(got, want)


def test_quasi_static_modes_are_the_full_models_equilibrium_away_from_trim():
    """At states far from the trim (10 % off the speed, so qbar/qbar_0 != 1; large angle of
    attack and rates; deflected dynamic modes) the residualized variant's f and h equal the
    full model's at the residualized modes' static equilibrium: their eta found here by
    scipy's root finder on the full model's own eta-dd rows (eta-dot zero), where an
    accelerometer's, a gyro's and a vane's quasi-static terms are what the full model's
    sensors see."""
    import scipy.optimize

    ac = _aircraft()
    full = aeframe.get_model("nonlinear-flexible", ac, thrust="constant", values=RESID_VALUES)
    res = aeframe.get_model("nonlinear-flexible", ac, modes=[1], residualized=[3, 4],
                            thrust="constant", values=RESID_VALUES)
    drop = aeframe.get_model("nonlinear-flexible", ac, modes=[1, 3, 4], thrust="constant",
                             values=RESID_VALUES)       # mode 2 dropped, as in ``res``
    rng = np.random.default_rng(7)
    for _ in range(4):
        x = res.default_state() + np.array([0.1 * ac.airspeed, 0.08, 0.1, 0.3, 0.02, 0.5]) \
            * rng.uniform(-1, 1, 6)
        u = np.array([[0.05 * rng.uniform(-1, 1)]])

        def state(eta34, x=x):          # drop's states: V alpha theta q eta1 eta3 eta4 + rates
            return np.r_[x[:4], x[4], eta34, x[5], 0.0, 0.0]

        def residual(eta34, u=u):
            return drop.f(state(eta34)[None], u, drop.values(), 0.0)[0, 8:]
        sol = scipy.optimize.root(residual, np.zeros(2), tol=1e-13)
        # (eta-dd of a unit deflection is ~omega^2 ~ 400: the equilibrium to ~1e-15 in eta)
        assert np.abs(residual(sol.x)).max() < 1e-12, residual(sol.x)
        xs = state(sol.x)[None]
        f_res = res.f(x[None], u, res.values(), 0.0)[0]
        f_drop = drop.f(xs, u, drop.values(), 0.0)[0]
        _close(f_res, f_drop[[0, 1, 2, 3, 4, 7]], rtol=1e-12)
        _close(res.h(x[None], u, res.values(), 0.0), drop.h(xs, u, drop.values(), 0.0), rtol=1e-12)
    assert full.state_names != res.state_names


def test_residualized_names_errors_and_parameters():
    """Option plumbing: the states of the dynamic modes only; a residualized mode's damping
    and rate coefficients are no parameters (the linear model's partition rule), its
    frequency, mass and coefficients are; named errors for a mode listed twice or out of
    range."""
    m = aeframe.get_model("nonlinear-flexible", "c2", residualized=[3, 4])
    assert m.state_names == ["V", "alpha", "theta", "q", "eta_1", "eta_2", "etadot_1",
                             "etadot_2"]
    assert m.context()["residualized"] == [3, 4] and m.context()["modes"] == [1, 2]
    names = set(m.parameters.names)
    assert {"omega_3", "M_4", "Ceta_3_alpha", "Ceta_3_eta_4", "Cz_eta_4", "Ceta_3_etadot_1"} <= names
    assert not {"zeta_3", "Cz_etadot_3", "Ceta_1_etadot_4", "Ceta_4_etadot_3"} & names
    lin = aeframe.get_model("residualized", "c2", keep=[1, 2])
    assert names - set(m.starting_values()) == set(lin.parameters.names) \
        - set(load_aircraft("c2").rigid_derivative_names())
    with pytest.raises(aeframe.ParameterError, match="both") as e:
        aeframe.get_model("nonlinear-flexible", "c2", modes=[1, 3], residualized=[3, 4])
    assert e.value.field == "residualized"
    with pytest.raises(aeframe.ParameterError, match="1..4") as e:
        aeframe.get_model("nonlinear-flexible", "c2", residualized=[5])
    assert e.value.field == "residualized"
    with pytest.raises(aeframe.ParameterError, match="twice"):
        aeframe.get_model("nonlinear-flexible", "c2", residualized=[3, 3])


@pytest.mark.parametrize("aircraft", ["c2", "flexwing"])
def test_residualized_variant_passes_the_conformance_suite(aircraft):
    """With the residualized modes' quantities free: a batch of distinct parameter sets equals
    each set alone, the model's complex-step ``jacobian`` equals central differences (h's
    derivatives with respect to a residualized mode's quantities included), simulation."""
    free = ["Cm_alpha", "CL_alpha", "omega_2", "M_2", "Ceta_2_alpha", "Cz_eta_2", "omega_1"]
    if aircraft == "c2":
        free += ["Ceta_2_eta_3", "Ceta_3_q"]
    m = aeframe.get_model("nonlinear-flexible", aircraft, modes=[1],
                          residualized=[2, 3] if aircraft == "c2" else [2], free=free)
    check_model(m)


def test_td_mle_fits_the_residualized_variant():
    """td-mle on a large-amplitude record simulated by the residualized variant itself (modes
    1, 2 dynamic, 3, 4 quasi-static): the truth within 3 standard errors from 10 % off."""
    ac = _aircraft()
    m = aeframe.get_model("nonlinear-flexible", ac, thrust="constant", free=FIT_FREE,
                          residualized=[3, 4])
    truth = m.theta0.copy()
    data, sigma = _record(m, truth, seed=2)
    start = truth * (1 + 0.1 * np.random.default_rng(2).uniform(-1, 1, truth.size))
    res = _fit(ac, data, start, residualized=[3, 4])
    assert res.converged
    z = np.array([(res.estimates[n] - t) / res.std[n] for n, t in zip(FIT_FREE, truth, strict=True)])
    assert np.abs(z).max() < 3.0, dict(zip(FIT_FREE, z.round(2), strict=True))
    assert np.allclose(np.sqrt(res.info["noise_variance"]), sigma, rtol=0.1)


RIGID_FREE = [n for n in FIT_FREE if not n.startswith(("omega_", "zeta_"))]


def _eq4(ac, est=None):
    """Eq. (4)'s equivalent derivatives (every mode residualized; the linear models' function,
    tested against python-control's modred) of the aircraft, its rigid derivatives replaced by
    the nonlinear estimates ``est`` (the starting values' map inverted: Cz_alpha = -CL_alpha -
    C_D,trim, Cz_delta = -CL_delta), in the nonlinear model's names."""
    nl = aeframe.get_model("nonlinear-flexible", ac, thrust="constant")
    start = nl.starting_values()
    cd_trim = -start["CL_alpha"] - ac.derivatives["Cz_alpha"]
    if est is not None:
        d = dict(ac.derivatives, Cz_alpha=-est["CL_alpha"] - cd_trim, Cz_delta=-est["CL_delta"],
                 **{k: est[k] for k in ("Cm_alpha", "Cm_q", "Cm_delta")})
        ac = dataclasses.replace(ac, derivatives=d)
    eq = equivalent_derivatives(ac)
    return {"CL_alpha": -eq["Cz_alpha"] - cd_trim, "CL_delta": -eq["Cz_delta"],
            "Cm_alpha": eq["Cm_alpha"], "Cm_q": eq["Cm_q"], "Cm_delta": eq["Cm_delta"]}


def test_quasi_static_fit_of_a_full_flexible_record_gives_the_equivalent_derivatives():
    """A record of the FULL model (C2, four dynamic modes, ±5 deg) fitted by the variant with
    every mode quasi-static (its elastic data known) and by the rigid variant (modes dropped):
    the quasi-static fit's equivalent derivatives (Eq. 4 at its estimates) and the rigid fit's
    estimates both lie near the Eq. (4) equivalent derivatives of the truth, within 2.5 % on
    CL_alpha, Cm_alpha, Cm_q, Cm_delta; the rigid fit is far from the true rigid derivatives
    (Cm_alpha 14 %), the quasi-static fit near them (0.2 %). CL_delta is the exception, as in
    the note (Eq. 4 predicts every rigid estimate but Cz_delta): 20 % and 45 % off."""
    ac = _aircraft()
    full = aeframe.get_model("nonlinear-flexible", ac, thrust="constant", free=RIGID_FREE)
    truth = dict(zip(RIGID_FREE, full.theta0, strict=True))
    data, _ = _record(full, full.theta0.copy(), seed=1)
    rigid_x0 = full.default_state()[:4].tolist()      # the reduced variants' own x0 (trim)
    data.metadata["initial_state"] = rigid_x0
    eq_true = _eq4(ac)
    res = _fit(ac, data, full.theta0, RIGID_FREE, modes=[], residualized=[1, 2, 3, 4])
    rig = _fit(ac, data, full.theta0, RIGID_FREE, modes=[])
    assert res.converged and rig.converged
    eq_res = _eq4(ac, res.estimates)
    for k, v in eq_true.items():
        rel_res = abs(eq_res[k] / v - 1)
        rel_rig = abs(rig.estimates[k] / v - 1)
        if k == "CL_delta":
            assert 0.2 < rel_res < 0.5 and 0.3 < rel_rig < 0.6, (rel_res, rel_rig)
        else:
            assert rel_res < 0.025 and rel_rig < 0.025, (k, rel_res, rel_rig)
    assert abs(res.estimates["Cm_alpha"] / truth["Cm_alpha"] - 1) < 0.005
    assert abs(rig.estimates["Cm_alpha"] / truth["Cm_alpha"] - 1) > 0.1


def test_a_record_declaring_another_models_initial_state_is_a_named_error():
    """The full model's record declares its 12-state x0: fitted by the quasi-static variant (4
    states) td-mle says so instead of starting the simulation silently at zero."""
    ac = _aircraft()
    full = aeframe.get_model("nonlinear-flexible", ac, thrust="constant")
    data, _ = _record(full, None, seed=1, duration=2.0)
    with pytest.raises(aeframe.DataError, match="12 values") as e:
        _fit(ac, data, np.zeros(0), [], modes=[], residualized=[1, 2, 3, 4])
    assert e.value.field == "metadata.initial_state"
