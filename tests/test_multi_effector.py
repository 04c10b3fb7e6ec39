"""Several named control effectors: aircraft files, models, data and fits (issue 21).

References are independent of aeframe's own code: the flexwing matrices are transcribed here from
the TOML file with plain numpy (Eqs. 1-2 and the sensor equations of docs/aircraft_file.md),
python-control's ``ss``/``modred``/``frequency_response`` reduce and evaluate them, Eq. (4) is
written out again with numpy, and the records that the estimators fit are built with plain numpy
inputs and ``scipy.signal.dlsim`` on that reference model.
"""

from __future__ import annotations

import tomllib
import warnings
from importlib import resources

import numpy as np
import pytest
from scipy import signal

import aeframe
from aeframe.core.data import TimeSeriesData, check_input_separability
from aeframe.core.errors import AircraftError, DataError, InputError

ct = pytest.importorskip("control")

G0 = 9.80665
EFFECTORS = ["bf", "wf_in", "wf_out"]
OMEGA = np.logspace(np.log10(0.2), np.log10(150.0), 120)


def _doc() -> dict:
    return tomllib.loads(resources.files("aeframe").joinpath("data", "flexwing.toml")
                         .read_text("utf-8"))


def reference_matrices(doc: dict, keep: list[int] | None = None):
    """``A, B, C, D`` of the full model (states alpha, q, eta, eta-dot; outputs alpha, q, a_z and
    the accelerometers), transcribed from the file. ``keep``: 0-based modes whose mode shapes
    the sensors see (a truncated model has no other mode, so no other mode reaches a sensor)."""
    f, ms, geo, der = doc["flight"], doc["mass"], doc["geometry"], doc["derivatives"]
    u, rho, g = f["airspeed"]["value"], f["density"]["value"], f["gravity"]["value"]
    m, iy = ms["mass"]["value"], ms["pitch_inertia"]["value"]
    S, c = geo["wing_area"]["value"], geo["chord"]["value"]
    ctl = doc["controls"]
    names = list(ctl)
    modes = doc["modes"]
    n, nu = len(modes), len(names)
    tau = c / (2 * u)
    qsc = 0.5 * rho * u**2 * S * c
    kz, km = rho * u * S / (2 * m), qsc / iy
    ns = 2 + 2 * n
    A, B = np.zeros((ns, ns)), np.zeros((ns, nu))
    A[0, 0], A[0, 1] = kz * der["Cz_alpha"], 1 + kz * der["Cz_q"] * tau
    A[1, 0], A[1, 1] = km * der["Cm_alpha"], km * der["Cm_q"] * tau
    for j, e in enumerate(names):
        B[0, j], B[1, j] = kz * ctl[e]["Cz"], km * ctl[e]["Cm"]
    for i, md in enumerate(modes):
        w = md["omega"]["value"] * 2 * np.pi        # the file states Hz
        keta = qsc / md["generalized_mass"]["value"]
        A[0, 2 + i], A[0, 2 + n + i] = kz * md["Cz_eta"], kz * md["Cz_etadot"] * tau
        A[1, 2 + i], A[1, 2 + n + i] = km * md["Cm_eta"], km * md["Cm_etadot"] * tau
        A[2 + i, 2 + n + i] = 1.0
        r = 2 + n + i
        A[r, 0], A[r, 1] = keta * md["C_alpha"], keta * md["C_q"] * tau
        for j in range(n):
            A[r, 2 + j] = keta * md["C_eta"][j]
            A[r, 2 + n + j] = keta * md["C_etadot"][j] * tau
        A[r, 2 + i] -= w**2
        A[r, r] -= 2 * md["zeta"] * w
        for j, e in enumerate(names):
            B[r, j] = keta * ctl[e]["Ceta"][i]
    keep = list(range(n)) if keep is None else keep
    Cr, Dr = [], []
    e_q = np.eye(ns)[1]
    az_c, az_d = u / g * (A[0] - e_q), u / g * B[0]
    Cr += [np.eye(ns)[0], e_q, az_c]
    Dr += [np.zeros(nu), np.zeros(nu), az_d]
    for sn in doc["sensors"]:
        x = sn["x"]["value"]
        phi = np.array(sn["phi"], dtype=float)
        phi[[i for i in range(n) if i not in keep]] = 0.0
        Cr.append(az_c - x / g * A[1] + phi @ A[2 + n:] / g)
        Dr.append(az_d - x / g * B[1] + phi @ B[2 + n:] / g)
    return A, B, np.array(Cr), np.array(Dr)


def reference_system(kind: str, doc: dict | None = None):
    """The python-control model of each family: the full transcription reduced by ``modred``."""
    doc = doc or _doc()
    n = len(doc["modes"])
    if kind == "full":
        return ct.ss(*reference_matrices(doc))
    if kind == "residualized":
        return ct.modred(ct.ss(*reference_matrices(doc)), list(range(2, 2 + 2 * n)), "matchdc")
    if kind == "truncated":     # mode 1 kept
        return ct.modred(ct.ss(*reference_matrices(doc, keep=[0])), [3, 5], "truncate")
    if kind == "rigid":
        return ct.modred(ct.ss(*reference_matrices(doc, keep=[])), list(range(2, 2 + 2 * n)),
                         "truncate")
    raise ValueError(kind)


def _relative_error(H: np.ndarray, ref: np.ndarray) -> float:
    """Largest error per (output, input) channel relative to that channel's largest magnitude."""
    return float(np.max(np.max(np.abs(H - ref), axis=0) / np.max(np.abs(ref), axis=0)))


# ---------------------------------------------------------------------------------------------
# models against python-control
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind, options", [("full", {}), ("residualized", {}), ("rigid", {}),
                                           ("truncated", {"keep": [1]})])
def test_flexwing_mimo_responses_match_python_control(kind, options):
    model = aeframe.get_model(kind, "flexwing", **options)
    assert model.input_names == EFFECTORS
    assert model.output_names == ["alpha", "q", "a_z", "a_z@tip_fwd", "a_z@tip_aft"]
    ref = reference_system(kind)
    Href = np.transpose(ct.frequency_response(ref, OMEGA).frdata, (2, 0, 1))
    H = model.frequency_response(OMEGA)
    assert H.shape == (OMEGA.size, 5, 3)
    assert _relative_error(H, Href) < 1e-8
    # the batched engine: several parameter sets at once, each against its own reference
    theta = np.array([model.theta0, model.theta0 * 1.1])
    Hb = model.frequency_response(OMEGA, theta)
    assert _relative_error(Hb[0], Href) < 1e-8
    ref1 = ct.ss(*[np.asarray(M) for M in (lambda s: (s.A, s.B, s.C, s.D))(
        model.statespace(theta[1]))])
    assert _relative_error(Hb[1], np.transpose(ct.frequency_response(ref1, OMEGA).frdata,
                                               (2, 0, 1))) < 1e-8


def test_batched_sensitivities_per_effector_match_finite_differences():
    model = aeframe.get_model("residualized", "flexwing")
    th = model.theta0
    H, dH = model.sensitivities(OMEGA, th)
    assert dH.shape == (OMEGA.size, 5, 3, len(model.free_names))
    h = 1e-6
    for k, name in enumerate(model.free_names):
        e = np.zeros_like(th)
        e[k] = h * max(1.0, abs(th[k]))
        fd = (model.frequency_response(OMEGA, th + e) - model.frequency_response(OMEGA, th - e)) \
            / (2 * e[k])
        assert _relative_error(dH[..., k] + 1e-30, fd + 1e-30) < 1e-6, name
    # an effector's derivative moves that effector's column only
    j = model.free_names.index("Cz_wf_in")
    assert np.all(dH[:, :, [0, 2], j] == 0) and np.any(dH[:, :, 1, j] != 0)


def test_equivalent_derivatives_per_effector_eq4():
    """Eq. (4) per effector, written out again: Gamma' = Gamma_x + Gamma_eta (K - Gamma_etaeta)^-1
    Gamma_eta,x on the columns alpha, q_hat and every control."""
    doc = _doc()
    f, geo, der, ctl = doc["flight"], doc["geometry"], doc["derivatives"], doc["controls"]
    qsc = 0.5 * f["density"]["value"] * f["airspeed"]["value"] ** 2 * geo["wing_area"]["value"] \
        * geo["chord"]["value"]
    modes = doc["modes"]
    cols = ["alpha", "q", *EFFECTORS]
    gx = np.array([[der["Cz_alpha"], der["Cz_q"], *[ctl[e]["Cz"] for e in EFFECTORS]],
                   [der["Cm_alpha"], der["Cm_q"], *[ctl[e]["Cm"] for e in EFFECTORS]]])
    ge = np.array([[md["Cz_eta"] for md in modes], [md["Cm_eta"] for md in modes]])
    gmx = np.array([[md["C_alpha"], md["C_q"], *[ctl[e]["Ceta"][i] for e in EFFECTORS]]
                    for i, md in enumerate(modes)])
    gmm = np.array([md["C_eta"] for md in modes])
    K = np.diag([md["generalized_mass"]["value"] * (2 * np.pi * md["omega"]["value"]) ** 2 / qsc
                 for md in modes])
    eq = gx + ge @ np.linalg.solve(K - gmm, gmx)
    expected = {f"C{a}_{x}": eq[r, c] for r, a in enumerate("zm") for c, x in enumerate(cols)}
    got = aeframe.equivalent_derivatives("flexwing")
    assert list(got) == list(expected)
    for k, v in expected.items():
        assert got[k] == pytest.approx(v, rel=1e-12), k
    # the residualized model's own Eq. (4) and the rigid parameter names per effector
    model = aeframe.get_model("residualized", "flexwing")
    assert model.equivalent_derivatives() == pytest.approx(got, rel=1e-12)
    assert model.free_names == ["Cz_alpha", "Cz_q", "Cz_bf", "Cz_wf_in", "Cz_wf_out",
                                "Cm_alpha", "Cm_q", "Cm_bf", "Cm_wf_in", "Cm_wf_out"]
    # one mode folded in: mode 1 only, mode 2 dropped
    eq1 = gx + ge[:, :1] @ np.linalg.solve(K[:1, :1] - gmm[:1, :1], gmx[:1])
    got1 = aeframe.equivalent_derivatives("flexwing", residualize=[1])
    assert got1["Cz_wf_out"] == pytest.approx(eq1[0, 4], rel=1e-12)
    assert got1["Cm_bf"] == pytest.approx(eq1[1, 2], rel=1e-12)


def test_effector_parameters_units_bounds_priors():
    model = aeframe.get_model("full", "flexwing", free=["Cz_bf", "Ceta_1_wf_out", "Cm_wf_in"],
                              bounds={"Cz_bf": (-1.0, 0.0)},
                              priors={"Cm_wf_in": aeframe.Normal(-0.25, 0.05)})
    p = model.parameters
    assert p["Cz_bf"].unit == "1/rad" and (p["Cz_bf"].lower, p["Cz_bf"].upper) == (-1.0, 0.0)
    assert p["Cm_wf_out"].lower == pytest.approx(-0.3 - 10.0)       # the rigid derivatives' rule
    assert p["Ceta_1_wf_out"].value == -0.45 and p["Ceta_2_bf"].value == 0.02
    assert p["Cm_wf_in"].prior is not None
    assert model.free_names == ["Cz_bf", "Cm_wf_in", "Ceta_1_wf_out"]


# ---------------------------------------------------------------------------------------------
# one effector: exactly as before
# ---------------------------------------------------------------------------------------------
def _c2_with_controls_table() -> str:
    text = resources.files("aeframe").joinpath("data", "c2.toml").read_text("utf-8")
    doc = tomllib.loads(text)
    ceta = [md["C_delta"] for md in doc["modes"]]
    lines = [ln for ln in text.splitlines()
             if not ln.startswith(("Cz_delta", "Cm_delta", "C_delta"))]
    i = lines.index("[[modes]]")
    table = ["[controls.delta]", f"Cz = {doc['derivatives']['Cz_delta']!r}",
             f"Cm = {doc['derivatives']['Cm_delta']!r}", f"Ceta = {ceta!r}", ""]
    return "\n".join(lines[:i] + table + lines[i:]) + "\n"


@pytest.mark.parametrize("kind, options", [("full", {}), ("residualized", {}), ("rigid", {}),
                                           ("truncated", {"keep": [1, 2]}),
                                           ("residualized", {"keep": [1]})])
def test_one_effector_in_a_controls_table_is_the_old_file_bit_for_bit(kind, options):
    old = aeframe.load_aircraft("c2")
    new = aeframe.aero.aircraft.parse_aircraft(_c2_with_controls_table(), source="c2 [controls]")
    assert new.control_names == ["delta"] and new.rigid_derivative_names() == list(
        aeframe.RIGID_DERIVATIVES)
    a, b = aeframe.get_model(kind, old, **options), aeframe.get_model(kind, new, **options)
    assert a.parameters.names == b.parameters.names
    sa, sb = a.statespace(), b.statespace()
    for M in "ABCD":
        assert np.array_equal(getattr(sa, M), getattr(sb, M)), M
    assert sa.input_names == sb.input_names == ["delta"]
    assert aeframe.equivalent_derivatives(old) == aeframe.equivalent_derivatives(new)


def test_flexwing_round_trips_through_toml():
    ac = aeframe.load_aircraft("flexwing")
    back = aeframe.aero.aircraft.parse_aircraft(ac.to_toml(), source="round trip")
    assert back.control_names == EFFECTORS
    assert [c.limits for c in back.controls] == [c.limits for c in ac.controls]
    assert ac.controls[0].limits == pytest.approx((np.radians(-20), np.radians(20)))
    H0 = aeframe.get_model("full", ac).frequency_response(OMEGA)
    H1 = aeframe.get_model("full", back).frequency_response(OMEGA)
    assert np.array_equal(H0, H1)
    # a single-delta aircraft keeps the old layout (no [controls] table)
    assert "[controls" not in aeframe.load_aircraft("c2").to_toml()


# ---------------------------------------------------------------------------------------------
# data with several inputs
# ---------------------------------------------------------------------------------------------
def test_simulated_frequency_several_inputs():
    data = aeframe.get_datasource("simulated-frequency", aircraft="flexwing", omega=OMEGA).load()
    assert data.input_names == EFFECTORS and data.response.shape == (OMEGA.size, 5, 3)
    Href = np.transpose(ct.frequency_response(reference_system("full"), OMEGA).frdata, (2, 0, 1))
    assert _relative_error(data.response, Href) < 1e-8


def test_simulated_time_several_inputs_matches_dlsim():
    dt = 0.01
    rng = np.random.default_rng(5)
    U = np.zeros((1500, 3))
    U[100:1400] = 0.01 * rng.standard_normal((1300, 3))
    data = aeframe.get_datasource("simulated-time", aircraft="flexwing", input=U, hold="zoh",
                                  sample_rate=1 / dt).load()
    assert data.input_names == EFFECTORS and np.array_equal(data.inputs, U)
    A, B, C, D = reference_matrices(_doc())
    _, y, _ = signal.dlsim(signal.cont2discrete((A, B, C, D), dt, "zoh"), U)
    assert np.max(np.abs(data.outputs - y)) < 1e-8 * np.max(np.abs(y))
    # by effector name, the others held at zero; the default flies each effector in turn
    d2 = aeframe.get_datasource("simulated-time", aircraft="flexwing",
                                input={"wf_out": {"kind": "doublet", "amplitude": 0.01}}).load()
    assert np.ptp(d2.inputs[:, 2]) > 0 and not np.any(d2.inputs[:, :2])
    d3 = aeframe.get_datasource("simulated-time", aircraft="flexwing").load()
    moving = [np.flatnonzero(d3.inputs[:, j]) for j in range(3)]
    assert moving[0].max() < moving[1].min() and moving[1].max() < moving[2].min()
    assert check_input_separability(d3, EFFECTORS) == []


def test_simulated_time_flies_a_multi_input_design_on_every_effector():
    """An orthogonal multisine for three inputs (aeframe.signals.oms): one column per effector,
    in the aircraft's order, mutually orthogonal, so the separability check is silent."""
    data = aeframe.get_datasource("simulated-time", aircraft="flexwing", sample_rate=50.0, input={
        "kind": "oms", "inputs": 3, "omega_min": 1.0, "omega_max": 30.0, "duration": 20.0,
        "amplitude": 0.01, "restarts": 0}).load()
    assert data.input_names == EFFECTORS and data.inputs.shape[1] == 3
    assert all(np.ptp(data.inputs[:, j]) > 0 for j in range(3))
    assert check_input_separability(data, EFFECTORS) == []
    with pytest.raises(InputError, match="drives 2"):
        aeframe.get_datasource("simulated-time", aircraft="flexwing", input={
            "kind": "oms", "inputs": 2, "restarts": 0}).load()


# ---------------------------------------------------------------------------------------------
# fits of a record made outside aeframe
# ---------------------------------------------------------------------------------------------
def external_record(seed: int = 11, noise: float = 0.02, same: bool = False,
                    duration: float = 60.0, dt: float = 0.02, f_max: float = 12.0
                    ) -> TimeSeriesData:
    """``duration`` s sampled every ``dt`` s: every effector excited at once by its own random-phase
    multisine (plain numpy; harmonics 0.3 Hz to ``f_max`` with independent random phases and
    amplitudes; the last 6 s at rest), held around each sample and flown through the reference
    model by ``scipy.signal.dlsim``; white noise of ``noise`` times each channel's RMS.
    ``same``: the first two effectors get one signal."""
    rng = np.random.default_rng(seed)
    T = float(duration)
    t = np.arange(int(round(T / dt))) * dt
    f = np.arange(1, int(round(10 * f_max)) + 1) / 10.0           # 0.1 Hz grid up to f_max
    f = f[f >= 0.3]
    U = np.zeros((t.size, 3))
    for j in range(3):
        a = rng.uniform(0.5, 1.0, f.size)
        ph = rng.uniform(0, 2 * np.pi, f.size)
        u = (a[:, None] * np.sin(2 * np.pi * f[:, None] * t + ph[:, None])).sum(axis=0)
        U[:, j] = np.radians(2.0) * u / np.max(np.abs(u))
    if same:
        U[:, 1] = U[:, 0]
    # start at trim and end there: a 2 s ramp in and out, then 6 s of rest while the aircraft
    # settles (the finite Fourier transform assumes a record that starts and ends at trim)
    taper = np.clip(np.minimum(t, T - 6.0 - t) / 2.0, 0.0, 1.0)
    U *= taper[:, None]
    # each sample held from half a sample before to half a sample after it (so no output with
    # feed-through, such as a wing-tip accelerometer, is sampled at a step of the input):
    # dlsim on half steps, the input repeated, the outputs read at the samples
    A, B, C, D = reference_matrices(_doc())
    half = U[np.minimum((np.arange(2 * t.size) + 1) // 2, t.size - 1)]
    _, y, _ = signal.dlsim(signal.cont2discrete((A, B, C, D), dt / 2, "zoh"), half)
    y = y[::2]
    sigma = noise * np.sqrt(np.mean(y**2, axis=0))
    y = y + sigma * rng.standard_normal(y.shape)
    return TimeSeriesData(t, U, y, EFFECTORS, ["alpha", "q", "a_z", "a_z@tip_fwd", "a_z@tip_aft"],
                          ["rad"] * 3, ["rad", "rad/s", "g", "g", "g"],
                          metadata={"source": "external flexwing record",
                                    "input_hold": "zoh-mid"})


@pytest.mark.parametrize("estimator", ["fd-mle", "td-mle"])
def test_fits_recover_every_effectors_derivatives(estimator):
    data = external_record()
    truth = aeframe.load_aircraft("flexwing").derivatives
    start = {k: 0.8 * truth[k] for k in aeframe.load_aircraft("flexwing").rigid_derivative_names()}
    model = aeframe.get_model("full", "flexwing", values=start)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = aeframe.get_estimator(estimator).fit(model, data)
    assert not any("separated" in w for w in res.warnings)
    assert len(res.parameter_names) == 10
    for n in res.parameter_names:
        z = (res.estimates[n] - truth[n]) / res.std[n]
        assert abs(z) < 3.0, (n, res.estimates[n], truth[n], res.std[n])


@pytest.mark.slow
def test_interval_coverage_over_40_external_records():
    """Monte-Carlo: 40 records (60 s at 25 Hz, harmonics to 5 Hz, 2 % noise, seeds 1000-1039),
    fd-mle and td-mle on the full model. Measured: fd-mle covers each derivative in 90-97.5 %
    of the replicates (pooled 94.5 %), td-mle in 92.5-100 % (pooled 96.75 %). 40 replicates
    resolve a 95 % coverage to +-3.4 % (one std): per derivative the floor is 85 %, and the
    pooled 400 intervals must lie within 3 std of 95 %."""
    truth = aeframe.load_aircraft("flexwing").derivatives
    names = aeframe.load_aircraft("flexwing").rigid_derivative_names()
    R = 40
    inside = {e: np.zeros((R, len(names)), bool) for e in ("fd-mle", "td-mle")}
    for r in range(R):
        data = external_record(seed=1000 + r, dt=0.04, f_max=5.0)
        for e in inside:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = aeframe.get_estimator(e).fit(aeframe.get_model("full", "flexwing"), data)
            inside[e][r] = [abs(res.estimates[n] - truth[n]) < 1.959964 * res.std[n]
                            for n in names]
    for e, hit in inside.items():
        per = hit.mean(axis=0)
        assert np.all(per >= 0.85), (e, dict(zip(names, per, strict=True)))
        assert 0.95 - 3 * 0.0109 <= hit.mean() <= 0.95 + 3 * 0.0109, (e, hit.mean())


def test_collinear_effectors_are_flagged_by_name():
    data = external_record(same=True)
    notes = check_input_separability(data, aeframe.get_model("rigid", "flexwing", biases=True))
    assert len(notes) == 1 and "cannot be separated" in notes[0] and "bf, wf_in" in notes[0]
    for est in ("fd-mle", "td-mle"):
        model = aeframe.get_model("rigid", "flexwing")
        with pytest.warns(aeframe.EstimationWarning, match=r"cannot be separated.*bf, wf_in"):
            res = aeframe.get_estimator(est).fit(model, data)
        assert any("bf, wf_in" in w for w in res.warnings)


def test_separability_threshold_is_the_singular_value_of_two_correlated_inputs():
    """Two centred unit-norm inputs with correlation rho: singular values sqrt(1 +- rho)."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((2, 4000))
    a -= a.mean()
    b -= b.mean()
    b -= (a @ b) / (a @ a) * a           # exactly orthogonal to a
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    for rho, flagged in ((0.99, False), (0.996, True)):
        x = rho * a + np.sqrt(1 - rho**2) * b
        d = TimeSeriesData(np.arange(a.size) * 0.01, np.column_stack([a, x]), a[:, None],
                           ["bf", "wf_in"], ["alpha"])
        notes = check_input_separability(d)
        assert bool(notes) is flagged, rho
        if flagged:
            assert f"{np.sqrt((1 - rho) / (1 + rho)):.2g}" in notes[0]
            assert "nearly collinear" in notes[0]
    d = TimeSeriesData(np.arange(a.size) * 0.01, np.column_stack([a, np.full(a.size, 0.3)]),
                       a[:, None], ["bf", "wf_in"], ["alpha"])
    assert "input 'wf_in' does not move" in check_input_separability(d)[0]


# ---------------------------------------------------------------------------------------------
# files: channel maps by effector name, named errors
# ---------------------------------------------------------------------------------------------
def _write_record(tmp_path, data: TimeSeriesData, drop: str | None = None):
    cols = ["time", *data.input_names, *data.output_names]
    arr = np.column_stack([data.t, np.degrees(data.inputs), data.outputs])
    keep = [i for i, c in enumerate(cols) if c != drop]
    path = tmp_path / "rec.csv"
    np.savetxt(path, arr[:, keep], delimiter=",", header=",".join(cols[i] for i in keep),
               comments="")
    cmap = tmp_path / "channels.toml"
    lines = ["[channels]", 'time = "time"']
    lines += [f'{e} = {{column = "{e}", unit = "deg"}}' for e in data.input_names]
    lines += [f'"{o}" = "{o}"' for o in data.output_names]
    cmap.write_text("\n".join(lines) + "\n")
    return path, cmap


@pytest.mark.parametrize("estimator", ["td-mle", "fd-mle"])
def test_aeframe_fit_several_inputs(tmp_path, capsys, estimator):
    """The command line on a CSV record whose channel map names the three effectors (the
    record of test_fits_recover_every_effectors_derivatives, trim removed by the reader, x0 and
    output biases estimated)."""
    data = external_record()
    path, cmap = _write_record(tmp_path, data)
    from aeframe.cli import main
    # a file's inputs are taken as measured continuous signals (cubic quadrature); this record's
    # are held, and a held staircase's transform is sinc(w dt/2) ~ 1 - (w dt)^2/24 times its
    # samples' -- 0.26 % at 12.5 rad/s, several std of these estimates: the band stops at
    # 6 rad/s (0.06 %), where the short period and the effectors' derivatives are seen
    band = ["--band", "0.3", "6"] if estimator == "fd-mle" else []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(["fit", str(path), "--aircraft", "flexwing", "--channels", str(cmap),
                   "--model", "full", "--estimator", estimator, *band])
    assert rc == 0
    names = aeframe.load_aircraft("flexwing").rigid_derivative_names()
    table: dict[str, tuple[float, float]] = {}
    for line in capsys.readouterr().out.splitlines():
        parts = line.split()        # the estimates table comes first (then the correlations)
        if parts and parts[0] in names and parts[0] not in table:
            table[parts[0]] = (float(parts[1]), float(parts[2]))
    truth = aeframe.load_aircraft("flexwing").derivatives
    assert sorted(table) == sorted(names)
    for n, (est, std) in table.items():
        assert abs(est - truth[n]) < 3 * std, (n, est, std)


def test_record_missing_an_effector_and_unknown_effector_are_named(tmp_path):
    data = external_record(seed=3)
    path, cmap = _write_record(tmp_path, data, drop="wf_out")
    text = cmap.read_text().replace('wf_out = {column = "wf_out", unit = "deg"}\n', "")
    cmap.write_text(text)
    with pytest.raises(DataError, match=r"missing channel 'wf_out'") as e:
        aeframe.get_datasource("flight-file", path=path, channels=cmap, aircraft="flexwing").load()
    assert e.value.field == "channels.wf_out"
    cmap.write_text(text + 'flap3 = {column = "bf", unit = "deg"}\n')
    with pytest.raises(DataError, match=r"unknown channel 'flap3'.*\['bf', 'wf_in', 'wf_out'\]"):
        aeframe.get_datasource("flight-file", path=path, channels=cmap, aircraft="flexwing").load()
    with pytest.raises(InputError, match=r"effector\(s\) \['flap3'\]") as e:
        aeframe.get_datasource("simulated-time", aircraft="flexwing",
                               input={"flap3": "doublet"}).load()
    assert e.value.field == "input.flap3"
    with pytest.raises(InputError, match="ambiguous"):
        aeframe.get_datasource("simulated-time", aircraft="flexwing", input="doublet").load()
    # a model input the record lacks (the estimators' one place for inputs)
    rec = TimeSeriesData(data.t, data.inputs[:, :2], data.outputs, EFFECTORS[:2],
                         data.output_names)
    with pytest.raises(DataError, match=r"no input channel\(s\) \['wf_out'\]"):
        aeframe.get_estimator("td-mle").fit(aeframe.get_model("rigid", "flexwing"), rec)


@pytest.mark.parametrize("edit, field", [
    (("[controls.bf]", "[controls.alpha]"), "controls.alpha"),
    (("[controls.bf]", "[controls.wf_2]"), "controls.wf_2"),
    (("Cz = -0.25\n", ""), "controls.bf.Cz"),
    (("Ceta = [0.05, 0.02]", "Ceta = [0.05]"), "controls.bf.Ceta"),
    (("Cm_q = -10.0", "Cm_q = -10.0\nCz_delta = -0.4"), "derivatives.Cz_delta"),
    (('limits = { min = -20.0, max = 20.0, unit = "deg" }',
      'limits = { min = 20.0, max = -20.0, unit = "deg" }'), "controls.bf.limits"),
    (('limits = { min = -20.0, max = 20.0, unit = "deg" }',
      'limits = { min = -20.0, max = 20.0, unit = "grad" }'), "controls.bf.limits.min.unit"),
    (("Cz = -0.25\n", "Cz = -0.25\nCl = 1.0\n"), "controls.bf.Cl"),
])
def test_controls_table_errors_name_the_field(edit, field):
    text = resources.files("aeframe").joinpath("data", "flexwing.toml").read_text("utf-8")
    assert edit[0] in text
    with pytest.raises(AircraftError) as e:
        aeframe.aero.aircraft.parse_aircraft(text.replace(edit[0], edit[1], 1), source="x.toml")
    assert e.value.field == field and e.value.fix


# ---------------------------------------------------------------------------------------------
# the flexibility criterion per effector
# ---------------------------------------------------------------------------------------------
def test_criterion_reports_each_effector():
    from aeframe.studies.criterion import flexibility_criterion
    res = flexibility_criterion("flexwing", noise=0.02, scales=[3.0, 1.0, 0.8], replicates=2,
                                data_options={"n_freq": 40, "omega_min": 0.5, "omega_max": 60})
    per = res.effector_crossings()
    assert list(per) == EFFECTORS
    for e, cr in per.items():
        assert cr["5pct"].parameter in (None, f"Cz_{e}", f"Cm_{e}")
    rep = res.report()
    for e in EFFECTORS:
        assert f"effector {e}:" in rep
    # the Eq. (4) prediction of each effector at the aircraft itself
    eq = aeframe.equivalent_derivatives("flexwing")
    i = res.own_index
    assert res.eq4["Cz_wf_out"][i] == pytest.approx(eq["Cz_wf_out"], rel=1e-12)


def test_aeframe_validate_several_inputs_writes_the_mimo_bode(tmp_path, capsys):
    """Fit one record of the three effectors, validate on another (a different seed): the
    validation reproduces the noise level (fit % ~98 on every channel: 2 % noise of each
    channel's RMS), writes the MIMO Bode of the new record beside its time plots, and the
    tables keep their columns for the long sensor names."""
    from aeframe.cli import main
    fit_dir, val_dir = tmp_path / "a", tmp_path / "b"
    fit_dir.mkdir()
    val_dir.mkdir()
    rec_a, map_a = _write_record(fit_dir, external_record(seed=11))
    rec_b, map_b = _write_record(val_dir, external_record(seed=12))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["fit", str(rec_a), "--aircraft", "flexwing", "--channels", str(map_a),
                     "--model", "full", "--estimator", "td-mle", "--out",
                     str(tmp_path / "fit")]) == 0
        capsys.readouterr()
        assert main(["validate", str(tmp_path / "fit" / "result.json"), str(rec_b),
                     "--channels", str(map_b), "--out", str(tmp_path / "val")]) == 0
    out = capsys.readouterr().out
    assert (tmp_path / "val" / "bode_mimo.png").is_file()
    rows = {}
    lines = out.splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.startswith("channel"))
    col = lines[head].index("fit %")
    for ln in lines[head + 2:]:
        if not ln.strip():
            break
        rows[ln.split()[0]] = float(ln[col - 4:col + 6])     # fit % read at its column
    assert sorted(rows) == sorted(["alpha", "q", "a_z", "a_z@tip_fwd", "a_z@tip_aft"])
    for n, fit_pct in rows.items():
        assert 97.5 < fit_pct < 98.5, (n, fit_pct)
