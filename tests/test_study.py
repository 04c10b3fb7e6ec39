"""Studies: spec validation, deterministic jobs, executors agree, resume, failures, report numbers.

The study aircraft is the conftest's one-mode made-up aircraft (numbers written in conftest, not
the preliminary c2/c3), so the Eq. (4) and F references below are closed forms of its numbers.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import aeframe
from aeframe import studies as study
from aeframe.core.errors import InputError
from aeframe.studies.executors import DaskExecutor, LocalExecutor, SerialExecutor, make_executor
from aeframe.studies.report import read_csv
from aeframe.studies.spec import _build_model

SMALL = """
[study]
name = "small"
seed = 11
replicates = 3
netcdf = false

[[aircraft]]
source = "{ac}"
label = "T1"
frequency_scale = [1.0, 0.7]

[[data]]
label = "sim"
noise = [0.03]
options = {{ n_freq = 40, omega_min = 0.5, omega_max = 80.0 }}

[[models]]
name = "full"

[[models]]
name = "rigid"

[[estimators]]
name = "fd-mle"
"""


@pytest.fixture
def ac_path(tmp_path, tiny1_spec, to_toml) -> Path:
    p = tmp_path / "tiny1.toml"
    p.write_text(to_toml(tiny1_spec), encoding="utf-8")
    return p


def _spec_file(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


@pytest.fixture
def small_spec(tmp_path, ac_path) -> study.StudySpec:
    return study.load_spec(_spec_file(tmp_path, SMALL.format(ac=ac_path.name)))


def _run(spec, out, executor=None, **kw):
    kw.setdefault("progress", False)
    kw.setdefault("figures", False)
    return study.run(spec, out, executor or SerialExecutor(), **kw)


# ---------------------------------------------------------------------------------------------
# spec validation
# ---------------------------------------------------------------------------------------------
BAD_SPECS = [
    # (edit of SMALL, field the message must name, phrase in the message)
    (("[[estimators]]", "[[estimator]]"), "estimator", "did you mean 'estimators'"),
    (('name = "rigid"', 'nme = "rigid"'), "models[2].nme", "did you mean 'name'"),
    (("replicates = 3", 'replicates = "3"'), "study.replicates", "must be an integer"),
    (("replicates = 3", "replicates = 0"), "study.replicates", ">= 1"),
    (('name = "rigid"', 'name = "rigd"'), "models[2].name", "available models"),
    (('name = "fd-mle"', 'name = "fdmle"'), "estimators[1].name", "fd-mle"),
    (("noise = [0.03]", "noise = [-0.1]"), "data[1].noise", "negative"),
    (("noise = [0.03]", 'noise = ["high"]'), "data[1].noise", "must be a number"),
    (("noise = [0.03]", "noise = [0.03, 0.03]"), "data[1].noise", "twice"),
    (("noise = [0.03]", "noise = [0.03]\nnoise_option = \"noise_level\""), "data[1].noise_option",
     "no option 'noise_level'"),
    (("frequency_scale = [1.0, 0.7]", "frequency_scale = [1.0, 0.0]"),
     "aircraft[1].frequency_scale", "not > 0"),
    (("n_freq = 40", "n_frq = 40"), "data[1].options.n_frq", "no option 'n_frq'"),
    (("n_freq = 40", "n_freq = 40, seed = 3"), "data[1].options.seed", "set by the study"),
    (('name = "fd-mle"', 'name = "fd-mle"\nsettings = { max_itr = 3 }'), "estimators[1].settings",
     "max_iter"),
    (('name = "fd-mle"', 'name = "fd-mle"\nmodels = ["nope"]'), "estimators[1].models",
     "no models entry labelled 'nope'"),
    (('name = "rigid"', 'name = "full"'), "models[2].label", "used twice"),
    (('name = "rigid"', 'name = "truncated"\noptions = { keep = [7] }'), "models[2].options",
     "does not exist"),
    (('name = "rigid"', 'name = "truncated"\noptions = { kep = [1] }'), "models[2].options",
     "kep"),
    (('name = "rigid"', 'name = "rigid"\noptions = { priors = { Cz_alpha = { kind = "gauss" } } }'),
     "models[2].options", "unknown prior kind"),
    (("seed = 11", "seed = 1.5"), "study.seed", "must be an integer"),
    (("netcdf = false", "netcdf = 0"), "study.netcdf", "true or false"),
    (("netcdf = false", "netcdf = false\ninterval = 1.5"), "study.interval", "(0, 1)"),
]


@pytest.mark.parametrize("edit, fld, phrase", BAD_SPECS, ids=[b[1] + ":" + b[2] for b in BAD_SPECS])
def test_spec_errors_name_the_key_and_fix(tmp_path, ac_path, edit, fld, phrase):
    text = SMALL.format(ac=ac_path.name)
    assert edit[0] in text
    bad = text.replace(edit[0], edit[1], 1)
    with pytest.raises(InputError) as ei:
        study.load_spec(_spec_file(tmp_path, bad))
    msg = str(ei.value)
    assert f"field '{fld}'" in msg, msg
    assert phrase in msg, msg
    assert "Fix:" in msg and "spec.toml" in msg


def test_spec_file_level_errors(tmp_path, ac_path):
    with pytest.raises(InputError, match="no such study spec"):
        study.load_spec(tmp_path / "nope.toml")
    with pytest.raises(InputError, match="not valid TOML"):
        study.load_spec(_spec_file(tmp_path, "[study\nname = 1"))
    no_models = SMALL.format(ac=ac_path.name).replace('[[models]]\nname = "full"\n\n', "") \
        .replace('[[models]]\nname = "rigid"\n', "")
    with pytest.raises(InputError, match="field 'models'.*missing section"):
        study.load_spec(_spec_file(tmp_path, no_models))
    missing_ac = SMALL.format(ac="no_such_aircraft.toml")
    with pytest.raises(InputError, match=r"field 'aircraft\[1\].source'"):
        study.load_spec(_spec_file(tmp_path, missing_ac))


def test_schema_table_in_docs_is_generated_from_the_schema():
    doc = Path(__file__).resolve().parents[1] / "docs" / "studies.md"
    assert study.schema_markdown() in doc.read_text("utf-8"), \
        "docs/studies.md is out of date: paste aeframe.study.schema_markdown() into it"


@pytest.mark.slow
def test_example_specs_validate():
    ex = Path(__file__).resolve().parents[1] / "examples" / "studies"
    for name in ("table1_montecarlo.toml", "flexibility_sweep.toml"):
        spec = study.load_spec(ex / name)
        assert study.expand_jobs(spec)
    t1 = study.expand_jobs(study.load_spec(ex / "table1_montecarlo.toml"))
    fd = [j for j in t1 if j.estimator == "fd-mle"]
    cases = {(j.aircraft, j.model) for j in fd}
    assert cases == {("C2", "full"), ("C2", "truncated[1,2]"), ("C2", "truncated[1]"),
                     ("C2", "rigid"), ("C3", "rigid")}
    assert {j.replicate for j in fd} == set(range(100))


# ---------------------------------------------------------------------------------------------
# jobs and seeds
# ---------------------------------------------------------------------------------------------
def test_jobs_and_seeds_depend_on_identity_not_order(tmp_path, ac_path):
    text = SMALL.format(ac=ac_path.name)
    a = study.expand_jobs(study.load_spec(_spec_file(tmp_path, text)))
    assert len(a) == 2 * 3 * 2          # scales x replicates x models
    assert len({j.id for j in a}) == len(a)
    # swapping the model tables changes the order, not the jobs or their seeds
    swapped = text.replace('name = "full"', "@@").replace('name = "rigid"', 'name = "full"') \
        .replace("@@", 'name = "rigid"')
    b = study.expand_jobs(study.load_spec(_spec_file(tmp_path, swapped, "b.toml")))
    assert [j.id for j in a] != [j.id for j in b]
    assert {j.id: j.data_seed for j in a} == {j.id: j.data_seed for j in b}
    # common random numbers: the data seed depends on the replicate only
    for rep in range(3):
        assert len({j.data_seed for j in a if j.replicate == rep}) == 1
    assert len({j.data_seed for j in a}) == 3
    # another study seed: other seeds and other job ids
    c = study.expand_jobs(study.load_spec(_spec_file(tmp_path, text.replace("seed = 11",
                                                                            "seed = 12"), "c.toml")))
    assert not {j.data_seed for j in a} & {j.data_seed for j in c}
    assert not {j.id for j in a} & {j.id for j in c}


def test_model_priors_and_bounds_from_tables(tmp_path, ac_path):
    text = SMALL.format(ac=ac_path.name).replace(
        'name = "rigid"', 'name = "rigid"\noptions = { priors = { Cz_alpha = { kind = "normal", '
        'mean = -4.0, std = 0.5 } }, bounds = { Cm_q = [-30.0, -5.0] } }')
    spec = study.load_spec(_spec_file(tmp_path, text))
    job = next(j for j in study.expand_jobs(spec) if j.model == "rigid")
    model = _build_model(job.model_name, aeframe.load_aircraft(ac_path), job.model_options)
    assert model.parameters["Cz_alpha"].prior == aeframe.Normal(mean=-4.0, std=0.5)
    assert (model.parameters["Cm_q"].lower, model.parameters["Cm_q"].upper) == (-30.0, -5.0)


def test_noise_free_level_runs_once(tmp_path, ac_path):
    text = SMALL.format(ac=ac_path.name).replace("noise = [0.03]", "noise = [0.0, 0.03]")
    jobs = study.expand_jobs(study.load_spec(_spec_file(tmp_path, text)))
    assert sum(j.noise == 0.0 for j in jobs) == 2 * 2       # scales x models, one replicate
    assert sum(j.noise == 0.03 for j in jobs) == 2 * 2 * 3


# ---------------------------------------------------------------------------------------------
# executors agree; the runner adds nothing to the plugins' numbers
# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_local_and_dask_executors_give_identical_tables(small_spec, tmp_path):
    pytest.importorskip("distributed")
    r1 = _run(small_spec, tmp_path / "local", LocalExecutor(workers=2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r2 = _run(small_spec, tmp_path / "dask", DaskExecutor(workers=2, processes=True))
    assert r1.n_ok == r2.n_ok == 12 and r1.n_failed == r2.n_failed == 0
    pids = {json.loads(p.read_text())["pid"] for p in (tmp_path / "local" / "jobs").glob("*.json")}
    assert len(pids) == 2 and os.getpid() not in pids        # both workers took jobs
    for name in ("results.csv", "summary.csv"):
        assert (tmp_path / "local" / name).read_bytes() == (tmp_path / "dask" / name).read_bytes()
    # and each number is what the public API gives for that job's seed, computed here
    jobs = study.expand_jobs(small_spec)
    job = next(j for j in jobs if j.model == "rigid" and j.scale == 0.7 and j.replicate == 2)
    ac = aeframe.load_aircraft(small_spec.aircraft[0].source).with_frequency_scale(0.7)
    data = aeframe.get_datasource("simulated-frequency", aircraft=ac, noise_relative=0.03,
                                  seed=job.data_seed, n_freq=40, omega_min=0.5,
                                  omega_max=80.0).load()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = aeframe.get_estimator("fd-mle").fit(aeframe.get_model("rigid", ac), data)
    rows = [r for r in read_csv(tmp_path / "dask" / "results.csv") if r["job_id"] == job.id]
    assert {r["parameter"]: float(r["estimate"]) for r in rows} == res.estimates
    assert {r["parameter"]: float(r["std"]) for r in rows} == res.std


# ---------------------------------------------------------------------------------------------
# resume
# ---------------------------------------------------------------------------------------------
def _job_events(out: Path) -> list[dict]:
    return [e for e in study.read_run_log(out) if e["event"] == "job"]


@pytest.mark.slow
def test_interrupted_study_resumes_to_the_same_table(small_spec, tmp_path):
    ref = tmp_path / "ref"
    _run(small_spec, ref)
    out = tmp_path / "out"
    first = _run(small_spec, out, max_jobs=5)
    assert (first.n_run, first.n_remaining) == (5, 7)
    done = {p.name: p.stat().st_mtime_ns for p in (out / "jobs").glob("*.json")}
    assert len(done) == 5
    with pytest.raises(InputError, match="--resume"):
        _run(small_spec, out)
    time.sleep(0.01)
    second = _run(small_spec, out, LocalExecutor(workers=2), resume=True)
    assert (second.n_done_before, second.n_run, second.n_remaining) == (5, 7, 0)
    # finished jobs were not rerun: untouched files, and each job finished once in the run log
    for name, mtime in done.items():
        assert (out / "jobs" / name).stat().st_mtime_ns == mtime
    ids = [e["id"] for e in _job_events(out)]
    assert sorted(ids) == sorted(j.id for j in study.expand_jobs(small_spec))
    for name in ("results.csv", "summary.csv"):
        assert (out / name).read_bytes() == (ref / name).read_bytes()
    third = _run(small_spec, out, resume=True)
    assert third.n_run == 0 and len(_job_events(out)) == 12
    from aeframe.cli import main
    before = (out / "results.csv").read_bytes()
    (out / "results.csv").unlink()
    assert main(["study", small_spec.source, "--out", str(out), "--report-only"]) == 0
    assert (out / "results.csv").read_bytes() == before


@pytest.mark.slow
def test_killed_subprocess_resumes_without_rerunning(tmp_path, ac_path):
    text = SMALL.format(ac=ac_path.name).replace("replicates = 3", "replicates = 12")
    spec_path = _spec_file(tmp_path, text)
    spec = study.load_spec(spec_path)
    n = len(study.expand_jobs(spec))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "aeframe.cli", "study", str(spec_path), "--out",
                             str(out), "--executor", "serial", "--no-progress"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and proc.poll() is None:
            if len(list((out / "jobs").glob("*.json"))) >= 4 if (out / "jobs").exists() else False:
                break
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    done = {p.name: p.stat().st_mtime_ns for p in (out / "jobs").glob("*.json")}
    assert 4 <= len(done) < n, "the study finished before it could be killed"
    res = _run(spec, out, resume=True)
    assert res.n_done_before == len(done) and res.n_run == n - len(done) and res.n_failed == 0
    for name, mtime in done.items():
        assert (out / "jobs" / name).stat().st_mtime_ns == mtime
    ids = [e["id"] for e in _job_events(out)]
    assert len(ids) == len(set(ids)) == n
    assert not list((out / "jobs").glob(".*.tmp"))


# ---------------------------------------------------------------------------------------------
# failures
# ---------------------------------------------------------------------------------------------
class _Explodes(aeframe.Estimator):
    def __init__(self, when: str = "always") -> None:
        self.when = when

    def fit(self, model, data):
        raise RuntimeError("boom: deliberately broken test estimator")


@pytest.fixture
def exploding_estimator():
    """A deliberately broken estimator, registered for one test only (serial executor)."""
    from aeframe.core.registry import REGISTRY
    aeframe.register("estimator", "test-explodes", replace=True)(_Explodes)
    yield "test-explodes"
    REGISTRY.unregister("estimator", "test-explodes")


@pytest.mark.slow
def test_failing_jobs_are_recorded_and_do_not_stop_the_others(tmp_path, ac_path,
                                                              exploding_estimator):
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("omega,alpha_re,alpha_im\n1.0,0.1,zero\n2.0,0.2,0.1\n", encoding="utf-8")
    text = SMALL.format(ac=ac_path.name) + f"""
[[data]]
label = "broken-file"
source = "frequency-file"
replicates = 1
options = {{ path = "{bad_csv.name}" }}

[[estimators]]
name = "test-explodes"
data = ["sim"]
models = ["rigid"]
"""
    spec = study.load_spec(_spec_file(tmp_path, text))
    jobs = study.expand_jobs(spec)
    out = tmp_path / "out"
    res = _run(spec, out)
    broken = [j for j in jobs if j.data == "broken-file" or j.estimator == "test-explodes"]
    assert res.n_failed == len(broken) == 4 + 6 and res.n_ok == len(jobs) - len(broken) == 12
    for j in broken:
        err = json.loads((out / "jobs" / f"{j.id}.error.json").read_text())
        assert err["status"] == "error" and err["job"]["id"] == j.id
        if j.data == "broken-file":
            assert (err["phase"], err["error_type"]) == ("data", "DataError")
            assert "'zero' is not a number" in err["message"]
        else:
            assert (err["phase"], err["error_type"]) == ("fit", "RuntimeError")
            assert "boom" in err["traceback"] and "Traceback" in err["traceback"]
        assert not (out / "jobs" / f"{j.id}.json").exists()
    fails = read_csv(out / "failures.csv")
    assert sorted(r["job_id"] for r in fails) == sorted(j.id for j in broken)
    assert "Failed jobs" in (out / "report.html").read_text()
    # a resume retries the failed jobs only; once the file is fixed they succeed
    good = aeframe.get_datasource("simulated-frequency", aircraft=str(ac_path), n_freq=20).load()
    from aeframe_plugins.datasources import write_frequency_file
    write_frequency_file(good, bad_csv)
    again = _run(spec, out, resume=True)
    assert again.n_run == len(broken) and again.n_ok == 4 and again.n_failed == 6
    for j in broken:
        assert (out / "jobs" / f"{j.id}.json").exists() == (j.data == "broken-file")
        assert (out / "jobs" / f"{j.id}.error.json").exists() == (j.data != "broken-file")


def test_executor_choice_errors():
    with pytest.raises(InputError, match="--executor"):
        make_executor("gpu")
    with pytest.raises(InputError, match="--scheduler"):
        make_executor("local", scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(InputError, match="--workers"):
        make_executor("local", workers=0)
    with pytest.raises(InputError, match="--workers"):
        make_executor("dask", workers=-1)


# ---------------------------------------------------------------------------------------------
# results: the summary statistics and the Eq. (4) column against independent computations
# ---------------------------------------------------------------------------------------------
def _eq4_one_mode(spec: dict, scale: float) -> tuple[dict[str, float], float]:
    """Eq. (4) of the note for a one-mode aircraft, from the raw numbers: (C', F)."""
    fl, geo, der = spec["flight"], spec["geometry"], spec["derivatives"]
    mode = spec["modes"][0]
    u, rho = fl["airspeed"][0], fl["density"][0]
    S, c = geo["wing_area"][0], geo["chord"][0]
    w = mode["omega"][0] * scale
    F = 1.0 / (2 * mode["generalized_mass"][0] * w**2 / (rho * u**2 * S * c) - mode["C_eta"][0])
    out = {}
    for x in ("alpha", "q", "delta"):
        out[f"Cz_{x}"] = der[f"Cz_{x}"] + F * mode["Cz_eta"] * mode[f"C_{x}"]
        out[f"Cm_{x}"] = der[f"Cm_{x}"] + F * mode["Cm_eta"] * mode[f"C_{x}"]
    return out, F


@pytest.mark.slow
def test_summary_statistics_and_eq4(small_spec, tmp_path, tiny1_spec):
    out = tmp_path / "out"
    _run(small_spec, out, figures=True)
    rows = read_csv(out / "results.csv")
    summ = read_csv(out / "summary.csv")
    assert len(rows) == 12 * 6
    z = 1.6448536269514722
    for s in summ:
        g = [r for r in rows if all(r[k] == s[k] for k in ("aircraft", "scale", "model",
                                                             "parameter"))]
        est = np.array([float(r["estimate"]) for r in g])
        sd = np.array([float(r["std"]) for r in g])
        true = float(s["true"])
        assert len(g) == int(s["n"]) == 3
        assert float(s["bias"]) == pytest.approx(est.mean() - true, rel=1e-12, abs=1e-15)
        assert float(s["rmse"]) == pytest.approx(np.sqrt(np.mean((est - true) ** 2)), rel=1e-12)
        assert float(s["empirical_sigma"]) == pytest.approx(est.std(ddof=1), rel=1e-12)
        assert float(s["mean_sigma"]) == pytest.approx(sd.mean(), rel=1e-12)
        assert float(s["coverage"]) == pytest.approx(np.mean(np.abs(est - true) <= z * sd))
        assert true == tiny1_spec["derivatives"][s["parameter"]]
        eq4, F = _eq4_one_mode(tiny1_spec, float(s["scale"]))
        assert float(s["eq4"]) == pytest.approx(eq4[s["parameter"]], rel=1e-12)
        assert float(s["F_max"]) == pytest.approx(F, rel=1e-12)
        assert (s["eq4_applies"] == "true") == (s["model"] == "rigid")
    # the full model is unbiased within its Monte-Carlo error; the rigid model is not, and
    # Eq. (4) says in which direction it errs for the most affected derivative
    full = [s for s in summ if s["model"] == "full"]
    assert all(abs(float(s["bias"])) < 5 * float(s["empirical_sigma"]) / math.sqrt(3) + 1e-12
               for s in full)
    rig = [s for s in summ if s["model"] == "rigid" and s["scale"] == "0.7"]
    worst = max(rig, key=lambda s: abs(float(s["eq4_rel"])))
    assert np.sign(float(worst["bias"])) == np.sign(float(worst["eq4"]) - float(worst["true"]))
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 3       # forest, coverage, bias vs F
    assert "Summary per condition" in page and "Eq. (4)" in page
    with (out / "results.csv").open() as fh:
        assert next(csv.reader(fh))[:3] == ["job_id", "aircraft", "scale"]


@pytest.mark.slow
def test_netcdf_per_job_and_resume_checks_it(tmp_path, ac_path):
    inference = pytest.importorskip("aeframe.inference")
    az = pytest.importorskip("arviz")
    text = SMALL.format(ac=ac_path.name).replace("netcdf = false", "netcdf = true\nnetcdf_draws = 400") \
        .replace("replicates = 3", "replicates = 1").replace("frequency_scale = [1.0, 0.7]",
                                                             "frequency_scale = [1.0]")
    spec = study.load_spec(_spec_file(tmp_path, text))
    out = tmp_path / "out"
    _run(spec, out)
    jobs = study.expand_jobs(spec)
    for j in jobs:
        rec = json.loads((out / "jobs" / f"{j.id}.json").read_text())
        idata = inference.load_netcdf(out / "jobs" / rec["netcdf"])
        draws = inference.posterior_draws(idata, rec["result"]["parameters"])
        for n, d in draws.items():
            assert d.size == 400
            sd = rec["result"]["std"][n]
            assert abs(d.mean() - rec["result"]["estimates"][n]) < 5 * sd / math.sqrt(400)
        assert inference.get_attrs(idata)["true_values"] == rec["truth"]
        # what a plain arviz user gets (files after a layout's first are filled into it)
        plain = az.from_netcdf(str(out / "jobs" / rec["netcdf"]))
        for n, d in draws.items():
            np.testing.assert_array_equal(plain.posterior[n].values, np.reshape(d, (4, -1)))
    (out / "jobs" / f"{jobs[0].id}.nc").unlink()       # an incomplete result is redone
    res = _run(spec, out, resume=True)
    assert res.n_run == 1 and (out / "jobs" / f"{jobs[0].id}.nc").exists()


@pytest.mark.slow
def test_mcmc_job_in_a_study(tmp_path, ac_path):
    if "mcmc" not in aeframe.available("estimator"):
        pytest.skip("no mcmc estimator registered")
    try:
        from aeframe.core.registry import REGISTRY
        REGISTRY.get("estimator", "mcmc")
    except aeframe.PluginError as exc:
        pytest.skip(f"mcmc estimator does not import yet: {exc}")
    text = SMALL.format(ac=ac_path.name).replace("replicates = 3", "replicates = 1") \
        .replace("frequency_scale = [1.0, 0.7]", "frequency_scale = [1.0]") \
        .replace('[[models]]\nname = "full"\n', "") + MCMC_SMALL
    spec = study.load_spec(_spec_file(tmp_path, text))
    res = _run(spec, tmp_path / "out")
    assert res.n_failed == 0, (tmp_path / "out" / "failures.csv").read_text()
    rows = read_csv(tmp_path / "out" / "results.csv")
    mc = {r["parameter"]: r for r in rows if r["estimator"] == "mcmc"}
    ml = {r["parameter"]: r for r in rows if r["estimator"] == "fd-mle"}
    assert {r["interval_method"] for r in mc.values()} == {"samples"}
    for n, r in mc.items():      # same data, flat priors: posterior mean ~ ML estimate
        assert abs(float(r["estimate"]) - float(ml[n]["estimate"])) < 0.5 * float(ml[n]["std"])


MCMC_SMALL = """
[[estimators]]
name = "mcmc"
[estimators.settings]
nwalkers = 16
max_steps = 400
n_tau = 10
check_every = 100
max_draws = 400
predictive = false
progress = false
"""


def test_cli_check_and_errors(tmp_path, ac_path, capsys):
    from aeframe.cli import main
    spec = _spec_file(tmp_path, SMALL.format(ac=ac_path.name))
    assert main(["study", str(spec), "--check"]) == 0
    assert "12 jobs" in capsys.readouterr().out
    bad = _spec_file(tmp_path, SMALL.format(ac=ac_path.name).replace("noise = [0.03]",
                                                                     "noise = [-1.0]"), "bad.toml")
    assert main(["study", str(bad), "--out", str(tmp_path / "o")]) == 1
    assert "data[1].noise" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
