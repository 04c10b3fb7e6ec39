"""Per-derivative adequacy (aeframe.estimation.relaxation): which derivatives a simplification
moves, tested against closed forms (Hausman's difference under nesting, the Eq. (4)
reparametrization of the rigid model), the spread of the shift over replicates, and the Table 1
Monte-Carlo's coverage."""

from __future__ import annotations

import json
import math
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

import aeframe
from aeframe.core.errors import InputError
from aeframe.core.result import EstimationResult
from aeframe.estimation.relaxation import (
    INFO_KEY,
    attach,
    per_derivative_adequacy,
    richer_model,
)

SIX = ["Cz_alpha", "Cz_q", "Cz_delta", "Cm_alpha", "Cm_q", "Cm_delta"]


def _data(ac: str = "c2", seed: int = 3, noise: float = 0.02):
    return aeframe.get_datasource("simulated-frequency", aircraft=ac, noise_relative=noise,
                                  seed=seed, n_freq=100, omega_min=0.5, omega_max=60.0).load()


def test_richer_model_lattice_keeps_free_parameters_values_and_bounds():
    rigid = aeframe.get_model("rigid", "c2", bounds={"Cm_q": (-60.0, -10.0)},
                              values={"Cz_q": -12.0}, fixed=["Cz_q"])
    full, label = richer_model(rigid)
    assert label == "full" and full.dynamic_modes == [0, 1, 2, 3]
    assert full.free_names == rigid.free_names == [n for n in SIX if n != "Cz_q"]
    assert full.parameters["Cz_q"].value == -12.0
    assert (full.parameters["Cm_q"].lower, full.parameters["Cm_q"].upper) == (-60.0, -10.0)
    chain = []
    m = aeframe.get_model("truncated", "c2", keep=[1])
    while (got := richer_model(m, "next")) is not None:
        m, label = got
        chain.append((label, [k + 1 for k in m.dynamic_modes], [k + 1 for k in
                                                                m.residualized_modes]))
    assert chain == [("residualized[1]", [1], [2, 3, 4]), ("residualized[1,2]", [1, 2], [3, 4]),
                     ("residualized[1,2,3]", [1, 2, 3], [4]), ("full", [1, 2, 3, 4], [])]
    assert richer_model(aeframe.get_model("rigid", "c2"), "next")[1] == "residualized"
    assert richer_model(aeframe.get_model("full", "c2")) is None
    with pytest.raises(InputError, match="step"):
        richer_model(rigid, "all")


def test_nested_models_give_hausmans_difference():
    """Richer = the same full model with mode 1's coupling derivatives freed as well (nested; the
    truth has them at their values), known noise (one weighting for both fits):
    Var(shift) = Var(rich) - Var(simple), Hausman's closed form for an efficient simple fit."""
    data = aeframe.get_datasource("simulated-frequency", aircraft="c2", seed=5, n_freq=100,
                                  omega_min=0.5, omega_max=60.0,
                                  noise_std={"alpha": 1e-3, "q": 1e-3, "a_z": 1e-2}).load()
    simple = aeframe.get_model("full", "c2")
    rich = aeframe.get_model("full", "c2").free(["Cm_eta_1", "Cz_eta_1"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rep = per_derivative_adequacy(simple, data, richer=rich, settings={"noise": "known"})
        est = aeframe.get_estimator("fd-mle", noise="known", covariance="white")
        s_rich, s_simple = est.fit(rich, data).std, est.fit(simple, data).std
    for n in SIX:
        hausman = math.sqrt(s_rich[n] ** 2 - s_simple[n] ** 2)
        got = rep["parameters"][n]["sigma_shift"]
        assert abs(got / hausman - 1) < 0.03, (n, got, hausman)
        assert not rep["parameters"][n]["moved"]
    assert rep["moved"] == []


def test_rigid_to_residualized_is_the_eq4_reparametrization():
    """The rigid model is the residualized one with Eq. (4)'s equivalent derivatives: the two
    estimates differ by that map exactly, the shift has no noise (sd 0), and the rigid estimate
    equals the residualized estimate's equivalent derivatives."""
    data = _data("c3", seed=2)
    rigid = aeframe.get_model("rigid", "c3")
    rep = per_derivative_adequacy(rigid, data, step="next")
    assert rep["richer"] == "residualized"
    res = aeframe.get_model("residualized", "c3",
                            values={n: p["richer"] for n, p in rep["parameters"].items()})
    eq = res.equivalent_derivatives()
    for n, p in rep["parameters"].items():
        assert abs(p["simple"] - eq[n]) <= 1e-6 * abs(eq[n]) + 1e-9, (n, p["simple"], eq[n])
        assert p["sigma_shift"] <= 1e-6 * p["sigma_simple"]
    assert {"Cm_alpha", "Cm_delta"} <= set(rep["moved"])


def test_summary_warning_and_json_carry_the_marks(tmp_path):
    data = _data(seed=3)
    model = aeframe.get_model("truncated", "c2", keep=[1])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = aeframe.get_estimator("fd-mle").fit(model, data)
    rep = per_derivative_adequacy(model, data)
    # the simplified refit is the result itself (same estimator and settings)
    assert np.allclose([rep["parameters"][n]["simple"] for n in SIX], r.theta, rtol=1e-10)
    attach(r, rep)
    text = r.summary()
    assert "per-derivative adequacy: truncated[1] relaxed to full" in text
    assert any(w.startswith("per-derivative adequacy: relaxing truncated[1] to full moves")
               for w in r.warnings)
    marks = {line.split()[0]: line.split()[-1] for line in text.splitlines()
             if line.startswith("  C")}
    assert marks["Cm_alpha"] == "MOVED" and marks["Cz_q"] == "ok"
    back = EstimationResult.load(r.save(tmp_path / "r.json"))
    assert back.info[INFO_KEY]["moved"] == rep["moved"]
    json.dumps(back.info[INFO_KEY])


def test_bad_settings_and_unrelaxable_models():
    data = _data()
    assert per_derivative_adequacy(aeframe.get_model("full", "c2"), data) is None
    rigid = aeframe.get_model("rigid", "c2")
    for kw in ({"threshold": -1.0}, {"threshold": math.nan}, {"level": 1.0}, {"level": True},
               {"tolerance": 1.5}):
        with pytest.raises(InputError):
            per_derivative_adequacy(rigid, data, **kw)
    with pytest.raises(InputError, match="does not estimate"):
        per_derivative_adequacy(rigid, data, richer=aeframe.get_model("full", "c2",
                                                                      free=["Cz_alpha"]))


def test_study_tables_and_report_show_the_marks(tmp_path):
    from aeframe import studies as study
    from aeframe.studies.executors import SerialExecutor
    from aeframe.studies.report import read_csv
    doc = {"study": {"name": "t", "seed": 1, "replicates": 2, "netcdf": False},
           "aircraft": [{"source": "c2"}],
           "data": [{"label": "sim", "noise": [0.02],
                     "options": {"n_freq": 60, "omega_min": 0.5, "omega_max": 60.0}}],
           "models": [{"name": "full"}, {"name": "rigid"}],
           "estimators": [{"name": "fd-mle", "settings": {"noise": "estimate"}}]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = study.run(study.parse_spec(doc), tmp_path, SerialExecutor(), progress=False,
                        figures=False)
    assert run.n_failed == 0
    by = {(r["model"], r["parameter"]): r for r in read_csv(tmp_path / "summary.csv")}
    assert by[("rigid", "Cm_alpha")]["moved"] == "1.0"
    assert by[("rigid", "Cm_alpha")]["n_relaxed"] == "2"
    assert by[("full", "Cm_alpha")]["moved"] == "nan" and by[("full", "Cm_alpha")]["n_relaxed"] == "0"
    tidy = read_csv(tmp_path / "results.csv")
    assert {r["moved"] for r in tidy if r["model"] == "full"} == {""}
    assert {r["moved"] for r in tidy if r["model"] == "rigid" and r["parameter"] == "Cz_q"} \
        == {"false"}
    assert all(float(r["shift"]) / float(r["shift_sd"]) < -10 for r in tidy
               if r["model"] == "rigid" and r["parameter"] == "Cm_alpha")
    page = (tmp_path / "report.html").read_text()
    assert "Per-derivative adequacy" in page


def _table1_study(tmp_path: Path, replicates: int):
    from aeframe import studies as study
    from aeframe.studies.executors import SerialExecutor
    from aeframe.studies.report import read_csv
    spec_path = Path(__file__).resolve().parents[1] / "examples/studies/table1_montecarlo.toml"
    doc = tomllib.loads(spec_path.read_text("utf-8"))
    doc["study"].update(replicates=replicates, netcdf=False)
    doc["estimators"] = [e for e in doc["estimators"] if e["name"] == "fd-mle"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = study.run(study.parse_spec(doc, source=str(spec_path)), tmp_path, SerialExecutor(),
                        progress=False, figures=False)
    assert run.n_failed == 0
    return read_csv(tmp_path / "summary.csv"), read_csv(tmp_path / "results.csv")


@pytest.mark.slow
def test_table1_montecarlo_marks_the_biased_pairs(tmp_path):
    """Done-when of issue 20 item 4 (fd-mle, 40 replicates of the Table 1 Monte-Carlo): every
    pair whose 90 % coverage is below 50 % is marked moved in >= 85 % of its replicates, every
    pair that covers (coverage >= 85 %) in <= 10 %; and the shift's sd on the same data is
    honest where it decides a mark: the shifts' spread over the replicates is their reported sd
    within 25 % on every pair whose shift is within 20 sd (on the grossly misfitting ones, shifts
    of 50-1000 sd, the neglected misfit curvature makes it up to ~1.3x small; no mark depends on
    it there)."""
    summary, tidy = _table1_study(tmp_path, 40)
    for r in summary:
        cov, n = float(r["coverage"]), int(r["n_relaxed"])
        moved = float(r["moved"]) if n else 0.0
        print(f"{r['aircraft']:3} {r['model']:15} {r['parameter']:9} coverage {cov:5.3f} "
              f"flagged {float(r['flagged']):4.2f} moved {moved:4.2f}")
        if cov < 0.5:
            assert n == 40 and moved >= 0.85, r
        if cov >= 0.85:
            assert moved <= 0.10, r
    groups: dict[tuple, list[tuple[float, float]]] = {}
    for r in tidy:
        if r["moved"] != "":
            groups.setdefault((r["aircraft"], r["model"], r["parameter"]), []).append(
                (float(r["shift"]), float(r["shift_sd"])))
    assert len(groups) == 24
    for key, pairs in groups.items():
        shift, sd = np.array(pairs).T
        ratio = float(np.std(shift, ddof=1) / np.mean(sd))
        z = float(np.median(np.abs(shift) / sd))
        print(key, f"sd(shift) / mean sd: {ratio:.3f}, median |shift|/sd {z:.1f}")
        if z < 20:
            assert 0.75 < ratio < 1.25, (key, ratio)
        else:
            assert 0.75 < ratio < 1.5, (key, ratio)


def test_shift_sd_on_records_from_trim_is_the_replicates_spread():
    """A time record that starts at trim and does not end there (C2's default design, 20 s at
    50 Hz, simulated by scipy's zoh with the input changing halfway between samples, not by
    aeframe): fd-mle estimates the record's transient term, so must the linearization of the
    shift. 30 replicates of rigid vs full: the shifts' spread over the replicates is their
    reported sigma_shift within 0.7-1.45 on every derivative (it was 0.17-0.30 with the leakage
    left in the weights), and the marks are the biased pairs: Cm_alpha and Cm_delta (the
    rigid model's Eq. (4) equivalents, 14 % and 7 % off) are marked in every replicate, a
    derivative whose rigid 90 % interval covers the truth in >= 85 % of them in <= 10 %."""
    from aeframe.studies import design
    from test_fd_transient import NOISE, scipy_zoh_mid_record
    exp = design.Experiment("c2", duration=20, sample_rate=50)
    u = np.atleast_2d(exp.input_samples().T).T
    full, rigid = aeframe.get_model("full", "c2"), aeframe.get_model("rigid", "c2")
    truth = {n: full.parameters[n].value for n in SIX}
    shift, sd, moved, covered = [], [], [], []
    for s in range(30):
        data, _ = scipy_zoh_mid_record(full, u, exp.dt, NOISE, seed=500 + s)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rep = per_derivative_adequacy(rigid, data)
        p = rep["parameters"]
        shift.append([p[n]["shift"] for n in SIX])
        sd.append([p[n]["sigma_shift"] for n in SIX])
        moved.append([n in rep["moved"] for n in SIX])
        covered.append([abs(p[n]["simple"] - truth[n]) <= 1.6449 * p[n]["sigma_simple"]
                        for n in SIX])
    ratio = np.std(shift, axis=0, ddof=1) / np.mean(sd, axis=0)
    assert np.all((ratio > 0.7) & (ratio < 1.45)), dict(zip(SIX, ratio.round(3), strict=True))
    moved_frac = np.mean(moved, axis=0)
    cover = np.mean(covered, axis=0)
    for i, n in enumerate(SIX):
        if n in ("Cm_alpha", "Cm_delta"):
            assert moved_frac[i] == 1.0 and cover[i] < 0.5, (n, moved_frac[i], cover[i])
        if cover[i] >= 0.85:
            assert moved_frac[i] <= 0.10, (n, moved_frac[i], cover[i])
