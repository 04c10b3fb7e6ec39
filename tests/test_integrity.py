"""Issue 12: no silent wrong answers, no lost study, no traceback at the front door.

Every case the issue lists is a test here with the issue's own inputs. Numbers are checked against
independent references (the aircraft's own derivatives for noise-free fits, closed-form
Nyquist frequencies, byte counts), never against the code's own output.
"""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import aeframe
from aeframe import studies as study
from aeframe.core.errors import AeframeError, AircraftError, DataError, InputError, ParameterError
from aeframe.studies.executors import SerialExecutor
from aeframe_plugins.datasources import write_frequency_file

LATIN1 = "# Flügel\n".encode("latin-1")        # b"\xfc": not UTF-8


def _rigid_data(n_freq: int = 60) -> aeframe.FrequencyResponseData:
    return aeframe.get_datasource("simulated-frequency", aircraft="c2", model="rigid",
                                  n_freq=n_freq).load()


# ---------------------------------------------------------------------------------------------
# silent wrong results
# ---------------------------------------------------------------------------------------------
def test_fdmle_refuses_an_unmatched_channel_az_re_im(tmp_path):
    d = _rigid_data()
    p = tmp_path / "resp.csv"
    write_frequency_file(d, p)
    p.write_text(p.read_text().replace("a_z_re", "az_re").replace("a_z_im", "az_im"))
    data = aeframe.get_datasource("frequency-file", path=p).load()
    assert "az" in data.output_names
    model = aeframe.get_model("rigid", "c2")
    with pytest.raises(DataError) as exc:
        aeframe.get_estimator("fd-mle").fit(model, data)
    msg = str(exc.value)
    assert "'az'" in msg and "a_z" in msg and "outputs=" in msg
    # explicitly chosen channels fit, and the summary says which were used
    res = aeframe.get_estimator("fd-mle", outputs=["alpha", "q"]).fit(model, data)
    truth = aeframe.load_aircraft("c2").derivatives
    for n in res.parameter_names:
        assert res.estimates[n] == pytest.approx(truth[n], rel=1e-6)
    assert "channels used: alpha, q" in res.summary()


def test_fdmle_refuses_n_z():
    d = _rigid_data()
    data = aeframe.FrequencyResponseData(d.omega, d.response, ["alpha", "q", "n_z"])
    model = aeframe.get_model("rigid", "c2")
    for est in ("fd-mle", "mcmc"):
        with pytest.raises(DataError, match=r"\['n_z'\].*\['alpha', 'q', 'a_z'\]"):
            aeframe.get_estimator(est).fit(model, data)
    with pytest.raises(DataError, match="not in the data"):
        aeframe.get_estimator("fd-mle", outputs=["a_z"]).fit(model, data)
    full = aeframe.get_estimator("fd-mle").fit(model, d)
    assert "channels used: alpha, q, a_z" in full.summary()


def test_kalman_refuses_an_unmatched_channel():
    data = aeframe.get_datasource("simulated-time", aircraft="c2", model="rigid", duration=4.0,
                                  seed=1).load()
    renamed = aeframe.TimeSeriesData(data.t, data.inputs, data.outputs, ["delta"],
                                     ["alpha", "q", "n_z"])
    with pytest.raises(DataError, match="n_z"):
        aeframe.get_estimator("ekf").fit(aeframe.get_model("rigid", "c2"), renamed)


def _flight_csv(tmp_path: Path, alpha_deg: bool = True) -> Path:
    """A plausible 50 Hz record: alpha in deg (~3 deg trim), q in deg/s, a_z in m/s^2 (1 g)."""
    t = np.arange(500) / 50.0
    delta = np.deg2rad(2.0) * (np.sin(2 * np.pi * 0.4 * t) > 0)
    alpha = 3.0 + 0.8 * np.sin(1.3 * t)
    q = 4.0 * np.cos(1.3 * t)
    az = 9.81 + 2.0 * np.sin(1.3 * t)
    p = tmp_path / "rec.csv"
    rows = ["time,elev,aoa,qb,accz"] + [f"{a},{b},{c},{d},{e}" for a, b, c, d, e in
                                        zip(t, delta, alpha, q, az, strict=True)]
    p.write_text("\n".join(rows) + "\n")
    return p


GOOD_MAP = {"time": "time", "delta": {"column": "elev", "unit": "rad"},
            "alpha": {"column": "aoa", "unit": "deg"}, "q": {"column": "qb", "unit": "deg/s"},
            "a_z": {"column": "accz", "unit": "m/s^2"}}


@pytest.mark.parametrize("channel, entry, phrase", [
    ("alpha", {"column": "aoa", "unit": "rad"}, 'unit = "deg"'),       # degrees declared as rad
    ("a_z", {"column": "accz", "unit": "g"}, 'unit = "m/s^2"'),        # m/s^2 declared as g
    ("q", {"column": "qb", "unit": "rad/s"}, 'unit = "deg/s"'),        # deg/s declared as rad/s
    ("q", {"column": "aoa", "unit": "deg/s"}, "mapped to both"),      # one column, two channels
])
def test_flight_file_plausibility(tmp_path, channel, entry, phrase):
    p = _flight_csv(tmp_path)
    ok = aeframe.get_datasource("flight-file", path=p, channels=GOOD_MAP, trim=None).load()
    assert np.max(np.abs(ok.outputs[:, 0])) == pytest.approx(np.deg2rad(3.8), rel=1e-3)
    bad = {**GOOD_MAP, channel: entry}
    with pytest.raises(DataError) as exc:
        aeframe.get_datasource("flight-file", path=p, channels=bad).load()
    assert phrase in str(exc.value) and "channels." in str(exc.value)
    if phrase != "mapped to both":     # the escape hatch for a record that really is that wild
        aeframe.get_datasource("flight-file", path=p, channels=bad, check_ranges=False).load()


def test_flight_file_sample_rate_and_band(tmp_path):
    p = _flight_csv(tmp_path)
    no_time = {k: v for k, v in GOOD_MAP.items() if k != "time"}
    with pytest.raises(DataError, match="sample_rate must be a positive number") as exc:
        aeframe.get_datasource("flight-file", path=p, channels=no_time, sample_rate=-10).load()
    assert "strictly increasing" not in str(exc.value)
    data = aeframe.get_datasource("flight-file", path=p, channels=GOOD_MAP, band=(200.0, 300.0)
                                  ).load()
    with pytest.raises(DataError, match="Nyquist") as exc:
        data.to_frequency_data()
    assert f"{np.pi * 50:.4g}" in str(exc.value)        # pi / dt at 50 Hz = 157.1 rad/s
    with pytest.raises(InputError, match="band must be"):
        aeframe.get_datasource("flight-file", path=p, channels=GOOD_MAP, band=(1, 2, 3)).load()


def test_real_valued_npz_response_is_rejected(tmp_path):
    d = _rigid_data()
    p = tmp_path / "mag.npz"
    np.savez(p, omega=d.omega, response=np.abs(d.response), output_names=np.array(d.output_names))
    with pytest.raises(DataError, match="real-valued"):
        aeframe.get_datasource("frequency-file", path=p).load()


def test_fixed_everything_or_free_and_fixed_is_an_error():
    from aeframe.core.parameters import RIGID_DERIVATIVES
    with pytest.raises(ParameterError, match="leaves no parameter"):
        aeframe.get_model("rigid", "c2", fixed=list(RIGID_DERIVATIVES))
    with pytest.raises(ParameterError, match="both as free and as fixed"):
        aeframe.get_model("rigid", "c2", free=["Cz_alpha", "Cm_q"], fixed=["Cm_q"])


# ---------------------------------------------------------------------------------------------
# study folders
# ---------------------------------------------------------------------------------------------
SPEC = """
[study]
name = "{name}"
seed = 3
replicates = {reps}
netcdf = {netcdf}
netcdf_draws = 64

[[aircraft]]
source = "c2"

[[data]]
noise = [0.05]
options = {{ n_freq = 30, model = "rigid" }}

[[models]]
name = "rigid"

[[estimators]]
name = "fd-mle"
"""


def _spec(tmp_path, name="s", reps=2, netcdf="false", file="spec.toml"):
    p = tmp_path / file
    p.write_text(SPEC.format(name=name, reps=reps, netcdf=netcdf))
    return p


def _run(spec_path, out, **kw):
    return study.run(study.load_spec(spec_path), out, SerialExecutor(), progress=False,
                     figures=False, **kw)


def test_resume_with_a_different_spec_is_refused_and_force_states_what_it_replaces(tmp_path):
    out = tmp_path / "out"
    _run(_spec(tmp_path), out)
    before = {p.name: p.read_bytes() for p in (out / "jobs").iterdir()}
    manifest = (out / "jobs.json").read_bytes()
    other = _spec(tmp_path, name="other", reps=3, file="other.toml")
    with pytest.raises(InputError, match="different study") as exc:
        _run(other, out, resume=True)
    assert "--force" in str(exc.value)
    assert {p.name: p.read_bytes() for p in (out / "jobs").iterdir()} == before
    assert (out / "jobs.json").read_bytes() == manifest
    # the same spec resumes; a re-formatted one (comments) has the same hash
    same = _spec(tmp_path, file="same.toml")
    same.write_text("# a comment\n" + same.read_text())
    assert _run(same, out, resume=True).n_run == 0
    res = _run(other, out, force=True)
    assert res.n_run == 3 and any("--force: replaced the previous study 's'" in n and
                                  "2 finished" in n for n in res.notes)
    assert json.loads((out / "jobs.json").read_text())["study"] == "other"


def test_a_locked_folder_is_refused_and_a_stale_lock_is_named(tmp_path):
    from aeframe.studies.store import StudyLock
    out = tmp_path / "out"
    spec = _spec(tmp_path)
    with StudyLock(out):
        with pytest.raises(InputError, match=f"in use by pid {os.getpid()}"):
            _run(spec, out)
    # a lock file left by a SIGKILLed run: its flock is gone, its text still names the holder
    (out / StudyLock.NAME).write_text("pid 4242424 on somehost since 2026-01-01\n")
    res = _run(spec, out)
    assert any("pid 4242424 on somehost" in n and "no longer running" in n for n in res.notes)
    assert (out / StudyLock.NAME).read_text() == ""       # released on return


def test_damaged_jobs_are_rerun_and_reported(tmp_path):
    pytest.importorskip("aeframe.inference")
    out = tmp_path / "out"
    spec = _spec(tmp_path, reps=3, netcdf="true")
    _run(spec, out)
    jobs = study.expand_jobs(study.load_spec(spec))
    nc = out / "jobs" / f"{jobs[0].id}.nc"
    rec0 = json.loads((out / "jobs" / f"{jobs[0].id}.json").read_text())
    assert rec0["netcdf_size"] == nc.stat().st_size
    nc.write_bytes(nc.read_bytes()[: nc.stat().st_size // 2])           # truncated .nc
    rec1 = out / "jobs" / f"{jobs[1].id}.json"
    doc = json.loads(rec1.read_text())
    del doc["result"]                                                    # valid JSON, no result
    rec1.write_text(json.dumps(doc))
    nc2 = out / "jobs" / f"{jobs[2].id}.nc"
    blob = bytearray(nc2.read_bytes())
    blob[len(blob) // 2] ^= 0xFF                                         # same size, one bit off
    nc2.write_bytes(bytes(blob))
    from aeframe.studies.report import write_report
    assert write_report(out, jobs, figures=False).html.exists()          # no KeyError
    res = _run(spec, out, resume=True)
    assert res.n_done_before == 0 and res.n_run == 3 and res.n_failed == 0
    note = next(n for n in res.notes if "damaged" in n)
    assert "3 damaged" in note and f"{jobs[2].id}: its netCDF file" in note and "checksum" in note
    assert jobs[0].id in note and f"the record says {rec0['netcdf_size']}" \
        in note
    assert jobs[1].id in note and "'result'" in note
    assert all(study.is_complete(out, j) for j in jobs)


def test_report_only_on_a_folder_that_is_not_a_study(tmp_path, capsys):
    from aeframe.cli import main
    spec = _spec(tmp_path)
    assert main(["study", str(spec), "--out", str(tmp_path / "nothing"), "--report-only"]) == 1
    assert "not a study folder" in capsys.readouterr().err
    assert not (tmp_path / "nothing").exists()
    out = tmp_path / "out"
    _run(spec, out)
    assert main(["study", str(spec), "--out", str(out), "--report-only"]) == 0
    other = _spec(tmp_path, name="other", reps=3, file="other.toml")
    assert main(["study", str(other), "--out", str(out), "--report-only"]) == 1
    assert "different study ('s')" in capsys.readouterr().err


def test_atomic_writes_fsync_file_and_folder(tmp_path, monkeypatch):
    from aeframe.core import io
    kinds = []
    real = os.fsync

    def spy(fd):
        kinds.append("dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file")
        real(fd)
    monkeypatch.setattr(os, "fsync", spy)
    io.atomic_write_text(tmp_path / "a.txt", "x")
    assert kinds == ["file", "dir"]


@pytest.mark.parametrize("estimator, phrase", [
    ('name = "mcmc"\nsettings = { nwalkers = -2 }', "nwalkers must be an integer >= 2"),
    ('name = "mcmc"\nsettings = { nwalkers = 12.5 }', "nwalkers must be an integer"),
    ('name = "ekf"', "cannot fit FrequencyResponseData"),
])
def test_check_constructs_estimators_with_their_settings(tmp_path, capsys, estimator, phrase):
    from aeframe.cli import main
    p = tmp_path / "s.toml"
    p.write_text(SPEC.format(name="s", reps=1, netcdf="false").replace('name = "fd-mle"',
                                                                       estimator))
    assert main(["study", str(p), "--check"]) == 1
    err = capsys.readouterr().err
    assert phrase in err and "estimators[1]" in err and "too few" not in err
    assert err.count("Fix:") == 1


def test_nwalkers_not_an_integer_is_not_too_few():
    with pytest.raises(InputError, match="nwalkers must be an integer") as exc:
        aeframe.get_estimator("mcmc", nwalkers=12.5).fit(aeframe.get_model("rigid", "c2"),
                                                          _rigid_data())
    assert "too few" not in str(exc.value)


@pytest.mark.slow
@pytest.mark.parametrize("executor", ["local", "dask"])
def test_workers_exit_when_the_parent_is_killed(tmp_path, executor):
    """SIGKILL the study's process: no worker outlives it -- the local pool's by aeframe's
    parent watch, a Dask LocalCluster's (nanny-started processes, all descendants counted) by
    distributed's own (measured: gone within 1 s)."""
    if executor == "dask":
        pytest.importorskip("distributed")
    spec = _spec(tmp_path, reps=400)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "aeframe.cli", "study", str(spec), "--out",
                             str(out), "--executor", executor, "--workers", "2", "--no-progress"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def children(pid):
        """Every descendant of ``pid`` (Dask's workers are grandchildren)."""
        kids: dict[int, list[int]] = {}
        for d in Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
                except OSError:
                    continue
                kids.setdefault(int(fields[1]), []).append(int(d.name))
        out, stack = [], [pid]
        while stack:
            for c in kids.get(stack.pop(), []):
                out.append(c)
                stack.append(c)
        return out
    try:
        deadline = time.time() + 120
        workers = []
        while time.time() < deadline and proc.poll() is None:
            jobs_dir = out / "jobs"
            if jobs_dir.exists() and len(list(jobs_dir.glob("*.json"))) >= 2:
                workers = children(proc.pid)
                if len(workers) >= 2:
                    break
            time.sleep(0.05)
        assert proc.poll() is None and len(workers) >= 2, "study ended before it was killed"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    deadline = time.time() + 30
    alive = list(workers)
    while alive and time.time() < deadline:
        alive = [w for w in alive if Path(f"/proc/{w}").exists()
                 and (Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z")]
        time.sleep(0.1)
    for w in alive:                     # leave nothing behind even if the test fails
        os.kill(w, signal.SIGKILL)
    assert not alive, f"workers {alive} outlived their killed parent"
    # the killed run's lock: released by the kernel, its text names the dead holder
    res = _run(spec, out, resume=True, max_jobs=0, report=False)
    assert any(f"pid {proc.pid} on" in n and "no longer running" in n for n in res.notes)


# ---------------------------------------------------------------------------------------------
# the front door
# ---------------------------------------------------------------------------------------------
def test_non_utf8_files_are_named_errors(tmp_path, to_toml, tiny1_spec):
    ac = tmp_path / "ac.toml"
    ac.write_bytes(LATIN1 + to_toml(tiny1_spec).encode())
    with pytest.raises(AircraftError, match="not UTF-8.*0xfc"):
        aeframe.load_aircraft(ac)
    sp = tmp_path / "spec.toml"
    sp.write_bytes(LATIN1 + SPEC.format(name="s", reps=1, netcdf="false").encode())
    with pytest.raises(InputError, match="not UTF-8"):
        study.load_spec(sp)
    csv_ = tmp_path / "f.csv"
    write_frequency_file(_rigid_data(), csv_)
    csv_.write_bytes(LATIN1 + csv_.read_bytes())
    with pytest.raises(DataError, match="not UTF-8"):
        aeframe.get_datasource("frequency-file", path=csv_).load()
    cmap = tmp_path / "map.toml"
    cmap.write_bytes(LATIN1 + b"[channels]\ntime = 1\n")
    with pytest.raises(DataError, match="not UTF-8"):
        aeframe.get_datasource("flight-file", path=_flight_csv(tmp_path), channels=cmap).load()


def test_plot_forest_with_an_unknown_var(tmp_path, capsys):
    from aeframe.cli import main
    from aeframe.inference import adapter
    res = aeframe.get_estimator("fd-mle").fit(aeframe.get_model("rigid", "c2"), _rigid_data())
    nc = adapter.save_netcdf(res.to_inference_data(), tmp_path / "X.nc")
    rc = main(["plot", "forest", str(nc), "--var", "Cz_beta", "--out", str(tmp_path / "f.png")])
    err = capsys.readouterr().err
    assert rc == 1 and "Cz_beta" in err and "Cm_alpha" in err


def test_bad_calls_are_named_errors(c2):
    with pytest.raises(ParameterError, match=r"\(lower, upper\)"):
        aeframe.get_model("rigid", "c2", bounds={"Cz_alpha": (-10.0, 0.0, 1.0)})
    with pytest.raises(InputError, match="get_model"):
        aeframe.get_estimator("fd-mle").fit("full", _rigid_data())
    with pytest.raises(AircraftError, match="empty aircraft name"):
        aeframe.load_aircraft("")
    assert aeframe.equivalent_derivatives("c2") == aeframe.equivalent_derivatives(c2)


def test_a_folder_named_c2_does_not_hide_the_builtin(tmp_path, monkeypatch, c2):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "c2").mkdir()
    assert aeframe.load_aircraft("c2").derivatives == c2.derivatives
    with pytest.raises(AircraftError, match="folder"):
        aeframe.load_aircraft("./c2")
    spec = study.load_spec(_spec(tmp_path))            # source = "c2" next to a folder c2/
    assert spec.resolved_aircraft["C2"].derivatives == c2.derivatives


def test_sigpipe_is_quiet(tmp_path):
    spec = _spec(tmp_path)
    exe = Path(sys.executable).with_name("aeframe")
    r = subprocess.run(f"'{exe}' study '{spec}' --check | head -1", shell=True,
                       capture_output=True, text=True, timeout=120)
    assert r.stdout.startswith("study 's'") and r.stdout.count("\n") == 1
    assert r.stderr == ""


def test_no_doubled_messages(tmp_path, capsys):
    from aeframe.cli import main
    p = tmp_path / "s.toml"
    p.write_text(SPEC.format(name="s", reps=1, netcdf="false").replace(
        'name = "rigid"', 'name = "truncated"\noptions = { keep = [9] }'))
    assert main(["study", str(p), "--check"]) == 1
    err = capsys.readouterr().err
    assert err.count("Fix:") == 1 and err.count("error:") == 1
    assert main(["criterion", "c2", "--replicates", "0"]) == 1
    err = capsys.readouterr().err
    assert err.count("aeframe criterion") == 1 and err.count("Fix:") <= 1


def test_table1_checks_its_output_folder_first(tmp_path, capsys, monkeypatch):
    from aeframe.cli import main
    from aeframe.studies import table1

    def never(*a, **k):
        raise AssertionError("Table 1 was computed before --out was checked")
    monkeypatch.setattr(table1, "compute_table1", never)
    monkeypatch.setattr("aeframe.cli.table1.compute_table1", never)
    afile = tmp_path / "afile"
    afile.write_text("")
    assert main(["table1", "--out", str(afile)]) == 1
    assert "is a file" in capsys.readouterr().err


def test_ragged_csv_row_on_its_file_line(tmp_path):
    p = tmp_path / "r.csv"
    p.write_text("# comment\n\nomega,alpha_re,alpha_im\n# another comment\n1.0,0.1,0.2\n"
                 "2.0,0.1\n3.0,0.1,0.2\n")
    with pytest.raises(DataError, match="line 6 has 2 fields"):
        aeframe.get_datasource("frequency-file", path=p).load()


def test_readme_testing_snippet_after_import_aeframe():
    code = "import aeframe\nprint(aeframe.testing.check_model.__name__)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "check_model"


def test_every_error_here_is_an_aeframe_error():
    assert issubclass(DataError, AeframeError) and issubclass(ParameterError, AeframeError)
