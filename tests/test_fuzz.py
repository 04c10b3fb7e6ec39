"""Property-based fuzzing of every parser and public entry point (issue 12).

Each property feeds generated and mutated inputs -- wrong types, missing and extra keys, NaN/inf,
empty, huge values, non-UTF-8 bytes -- and asserts that the call either works or raises an
:class:`~aeframe.core.errors.AeframeError` subclass; the command line must exit 0, 1 or 2 with at
most one ``error:`` line and never a traceback.

Runs are reproducible (``derandomize=True``, no example database). The normal run uses a modest
number of examples per entry point (:data:`N_FAST`); the ``slow`` marker repeats each property
with :data:`N_SLOW`. For exploration: ``AEFRAME_FUZZ_N`` (examples of the normal run),
``AEFRAME_FUZZ_RANDOM=1`` (fresh random examples), ``AEFRAME_FUZZ_COLLECT=1`` (record other
exceptions instead of failing) and ``AEFRAME_FUZZ_REPORT=path.json`` (examples tried per entry
point and the exceptions collected).
"""

from __future__ import annotations

import atexit
import contextlib
import copy
import io
import json
import math
import os
import tomllib
import warnings
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import aeframe
from aeframe.core.errors import AeframeError

N_FAST = int(os.environ.get("AEFRAME_FUZZ_N", "60"))
N_SLOW = 500

#: entry point -> examples tried (all runs of this process)
TRIED: Counter[str] = Counter()


def _report() -> None:
    path = os.environ.get("AEFRAME_FUZZ_REPORT")
    if path and TRIED:
        Path(path).write_text(json.dumps(
            {"tried": dict(sorted(TRIED.items())),
             "other_exceptions": [{"entry": k[0], "type": k[1], "at": k[2], "count": v}
                                  for k, v in sorted(FOUND.items())]}, indent=2) + "\n")


atexit.register(_report)

SIZES = [pytest.param(N_FAST, id="fast"), pytest.param(N_SLOW, id="slow",
                                                       marks=pytest.mark.slow)]


def _fuzz(n: int, strategy: st.SearchStrategy, prop: Callable[[Any], None]) -> None:
    """Run ``prop`` on ``n`` reproducible examples of ``strategy``."""
    @settings(max_examples=n, deadline=None, derandomize=not RANDOM, database=None,
              print_blob=False,
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def inner(x):
        prop(x)
    inner()


#: AEFRAME_FUZZ_COLLECT=1: record other exceptions (type, raising line) instead of failing, to
#: survey a code base; the normal run fails on the first one (and hypothesis shrinks it)
COLLECT = os.environ.get("AEFRAME_FUZZ_COLLECT") == "1"
#: AEFRAME_FUZZ_RANDOM=1: fresh random examples (exploration); CI runs derandomized
RANDOM = os.environ.get("AEFRAME_FUZZ_RANDOM") == "1"
FOUND: Counter[tuple[str, str, str]] = Counter()


def works_or_aeframe_error(name: str, fn: Callable[[], Any]) -> None:
    """Call ``fn``; anything but success or an AeframeError fails the property."""
    TRIED[name] += 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            fn()
        except AeframeError:
            pass
        except Exception as exc:
            if not COLLECT:
                raise
            import traceback
            frames = [f for f in traceback.extract_tb(exc.__traceback__)
                      if "/tests/" not in f.filename]
            where = f"{frames[-1].filename.split('/')[-1]}:{frames[-1].lineno}" if frames else "?"
            FOUND[(name, type(exc).__name__, where)] += 1


# ---------------------------------------------------------------------------------------------
# generic mutation of a parsed TOML document
# ---------------------------------------------------------------------------------------------
ODD = st.one_of(
    st.booleans(), st.integers(-10**20, 10**20), st.just(10**400),
    st.floats(allow_nan=True, allow_infinity=True), st.just(1e308), st.just(-0.0),
    st.text(max_size=12), st.just(""), st.just("c2"), st.just("../"),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
    st.lists(st.integers(-3, 12), max_size=4), st.lists(st.text(max_size=4), max_size=3),
    st.dictionaries(st.text(max_size=6), st.integers(-5, 5), max_size=3), st.just([]),
    st.just({}),
)


def _paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path into nested dicts and lists."""
    out = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out.append((*prefix, k))
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out.append((*prefix, i))
            out += _paths(v, (*prefix, i))
    return out


@st.composite
def mutated(draw, base: dict, extra_keys: list[str]) -> dict:
    """``base`` with 1-4 random mutations: delete a key, replace a value, add an extra key."""
    doc = json.loads(json.dumps(base))         # deep copy of plain data
    for _ in range(draw(st.integers(1, 4))):
        paths = _paths(doc)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        action = draw(st.sampled_from(["delete", "replace", "replace", "add"]))
        if action == "delete":
            del parent[path[-1]]
        elif action == "replace":
            parent[path[-1]] = copy.deepcopy(draw(ODD))    # st.just([]) is one shared object
        else:
            target = parent[path[-1]] if isinstance(parent[path[-1]], dict) else parent
            if isinstance(target, dict):
                extra = draw(st.sampled_from([*extra_keys, "zz_extra"]))
                target[extra] = copy.deepcopy(draw(ODD))
    return doc


def to_toml(doc: dict) -> str:
    """Any JSON-like document as TOML: ``key = value`` lines with inline tables and arrays."""
    def key(k: Any) -> str:
        return json.dumps(str(k))

    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
                else repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v if x is not None) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{key(k)} = {val(x)}" for k, x in v.items()
                                   if x is not None) + "}"
        return json.dumps(str(v))
    return "\n".join(f"{key(k)} = {val(v)}" for k, v in doc.items() if v is not None) + "\n"


BYTES = st.one_of(st.binary(max_size=300), st.just(b""), st.just(b"\xff\xfe\x00"),
                  st.just("\u00fc".encode("latin-1") * 5), st.just(b"a = 1\n\x00"))


# ---------------------------------------------------------------------------------------------
# aircraft TOML
# ---------------------------------------------------------------------------------------------
C2_DOC = tomllib.loads(aeframe.load_aircraft("c2").to_toml())


@pytest.mark.parametrize("n", SIZES)
def test_fuzz_aircraft_toml(n):
    def prop(doc):
        works_or_aeframe_error("aircraft TOML (parse_aircraft)",
                               lambda: aeframe.parse_aircraft(to_toml(doc)).flexibility_index())
    _fuzz(n, mutated(C2_DOC, ["modes", "flight", "mass", "name", "C_eta"]), prop)


@pytest.mark.parametrize("n", SIZES)
def test_fuzz_aircraft_files_and_names(n, tmp_path):
    def prop(x):
        if isinstance(x, bytes):
            p = tmp_path / "ac.toml"
            p.write_bytes(x)
            works_or_aeframe_error("aircraft file bytes (load_aircraft)",
                                   lambda: aeframe.load_aircraft(p))
        else:
            works_or_aeframe_error("aircraft name (load_aircraft, equivalent_derivatives)",
                                   lambda: aeframe.equivalent_derivatives(x))
    _fuzz(n, st.one_of(BYTES, ODD, st.sampled_from(["", " ", ".", "/", "C2", "c3.toml", "c2/"])),
          prop)


# ---------------------------------------------------------------------------------------------
# models (options as a user or a study spec gives them)
# ---------------------------------------------------------------------------------------------
MODEL_OPTS = st.fixed_dictionaries({}, optional={
    "keep": ODD, "free": ODD, "fixed": ODD, "values": st.one_of(ODD, st.dictionaries(
        st.sampled_from(["Cz_alpha", "Cm_q", "omega_1", "nope"]), ODD, max_size=2)),
    "bounds": st.one_of(ODD, st.dictionaries(st.sampled_from(["Cz_alpha", "Cm_q", "nope"]), ODD,
                                             max_size=2)),
    "priors": st.one_of(ODD, st.dictionaries(st.sampled_from(["Cz_alpha", "nope"]), ODD,
                                             max_size=1)),
    "bogus": ODD})


@pytest.mark.parametrize("n", SIZES)
def test_fuzz_model_options(n):
    def prop(x):
        name, opts = x
        works_or_aeframe_error("model options (get_model)",
                               lambda: aeframe.get_model(name, "c2", **opts).statespace())
    _fuzz(n, st.tuples(st.sampled_from(["full", "truncated", "residualized", "rigid"]),
                       MODEL_OPTS), prop)


# ---------------------------------------------------------------------------------------------
# frequency files
# ---------------------------------------------------------------------------------------------
def _freq_csv_lines() -> list[str]:
    d = aeframe.get_datasource("simulated-frequency", aircraft="c2", model="rigid",
                               n_freq=6).load()
    buf = ["# aeframe frequency-response file", "omega,alpha_re,alpha_im,q_re,q_im,a_z_re,a_z_im"]
    for i, w in enumerate(d.omega):
        row = [repr(float(w))]
        for k in range(3):
            row += [repr(float(d.response[i, k, 0].real)), repr(float(d.response[i, k, 0].imag))]
        buf.append(",".join(row))
    return buf


FREQ_LINES = _freq_csv_lines()
CELLS = st.one_of(st.sampled_from(["nan", "inf", "-inf", "", "1e400", "0", "-1", "x", "1,2",
                                   '"', "a_z_std", "alpha_mag_db", "frequency_hz"]),
                  st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=5))


@st.composite
def mutated_lines(draw, lines: list[str]) -> str:
    """CSV lines with cells replaced, lines dropped, duplicated or added."""
    out = [ln.split(",") for ln in lines]
    for _ in range(draw(st.integers(1, 5))):
        action = draw(st.sampled_from(["cell", "cell", "drop", "dup", "ragged", "add"]))
        if not out:
            out.append([draw(CELLS)])
            continue
        i = draw(st.integers(0, len(out) - 1))
        if action == "cell":
            if out[i]:
                out[i][draw(st.integers(0, len(out[i]) - 1))] = draw(CELLS)
        elif action == "drop":
            del out[i]
        elif action == "dup":
            out.insert(i, list(out[i]))
        elif action == "ragged":
            out[i] = out[i][:-1] if draw(st.booleans()) else out[i] + [draw(CELLS)]
        else:
            out.insert(i, [draw(CELLS) for _ in range(draw(st.integers(0, 8)))])
    return "\n".join(",".join(r) for r in out) + "\n"


@pytest.mark.parametrize("n", SIZES)
def test_fuzz_frequency_csv(n, tmp_path):
    model = aeframe.get_model("rigid", "c2")

    def prop(x):
        p = tmp_path / "f.csv"
        p.write_bytes(x) if isinstance(x, bytes) else p.write_text(x)

        def go():
            data = aeframe.get_datasource("frequency-file", path=p).load()
            aeframe.get_estimator("fd-mle", max_iter=3).fit(model, data)
        works_or_aeframe_error("frequency file CSV (frequency-file + fd-mle)", go)
    _fuzz(n, st.one_of(mutated_lines(FREQ_LINES), BYTES), prop)


@pytest.mark.parametrize("n", SIZES)
def test_fuzz_frequency_npz(n, tmp_path):
    arrays = st.one_of(
        st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=6).map(np.array),
        st.lists(st.complex_numbers(allow_nan=True, allow_infinity=True), max_size=6).map(
            np.array),
        st.just(np.zeros((3, 2, 1), complex)), st.just(np.ones((6, 3), complex)),
        st.just(np.array(["alpha", "q", "a_z"])), st.just(np.array("alpha")),
        st.just(np.array([], dtype=float)), st.just(np.arange(1.0, 7.0)))

    def prop(x):
        p = tmp_path / "f.npz"
        np.savez(p, **{k: v for k, v in x.items()})
        works_or_aeframe_error("frequency file NPZ (frequency-file)",
                               lambda: aeframe.get_datasource("frequency-file", path=p).load())
    _fuzz(n, st.fixed_dictionaries({}, optional={
        "omega": arrays, "response": arrays, "output_names": arrays, "input_names": arrays,
        "noise_std": arrays}), prop)


# ---------------------------------------------------------------------------------------------
# flight files and channel maps
# ---------------------------------------------------------------------------------------------
def _flight_lines() -> list[str]:
    t = np.arange(60) / 20.0
    rows = ["time,delta,alpha,q,a_z"]
    rows += [f"{a:.3f},{0.01 * (a > 1):.4f},{0.05 + 0.01 * np.sin(a):.5f},"
             f"{0.02 * np.cos(a):.5f},{1 + 0.1 * np.sin(a):.5f}" for a in t]
    return rows


FLIGHT_LINES = _flight_lines()
CHANNEL = st.sampled_from(["time", "delta", "alpha", "q", "a_z", "beta", "_optional"])
ENTRY = st.one_of(ODD, st.fixed_dictionaries({}, optional={
    "column": st.one_of(st.integers(-1, 7), st.sampled_from(["time", "alpha", "q", "nope"]), ODD),
    "unit": st.one_of(st.sampled_from(["deg", "rad", "deg/s", "g", "m/s^2", "ft/s²", "s", "ms",
                                       "furlong"]), ODD),
    "scale": ODD, "offset": ODD}))
CHANNEL_MAPS = st.one_of(st.none(), st.dictionaries(CHANNEL, ENTRY, max_size=6), ODD)
READ_OPTS = st.fixed_dictionaries({}, optional={
    "sample_rate": ODD, "start": ODD, "stop": ODD, "band": ODD, "trim": ODD,
    "trim_duration": ODD, "noise_std": st.one_of(ODD, st.dictionaries(CHANNEL, ODD, max_size=2)),
    "delimiter": st.sampled_from([",", ";", " ", "\t", ""]), "variable": ODD})


@pytest.mark.parametrize("n", SIZES)
def test_fuzz_flight_files(n, tmp_path):
    def prop(x):
        content, cmap, opts = x
        p = tmp_path / "rec.csv"
        p.write_bytes(content) if isinstance(content, bytes) else p.write_text(content)

        def go():
            data = aeframe.get_datasource("flight-file", path=p, channels=cmap, **opts).load()
            data.to_frequency_data()
        works_or_aeframe_error("flight file (flight-file, channel map dict, to_frequency_data)",
                               go)
    _fuzz(n, st.tuples(st.one_of(mutated_lines(FLIGHT_LINES), st.just("\n".join(FLIGHT_LINES)),
                                 BYTES), CHANNEL_MAPS, READ_OPTS), prop)


@pytest.mark.parametrize("n", SIZES)
def test_fuzz_channel_map_files(n, tmp_path):
    rec = tmp_path / "rec.csv"
    rec.write_text("\n".join(FLIGHT_LINES) + "\n")

    def prop(x):
        p = tmp_path / "map.toml"
        if isinstance(x, bytes):
            p.write_bytes(x)
        else:
            p.write_text(to_toml({"channels": x}) if isinstance(x, dict) else to_toml(
                {"other": x}))
        works_or_aeframe_error("channel map TOML file (flight-file)",
                               lambda: aeframe.get_datasource("flight-file", path=rec,
                                                              channels=p).load())
    _fuzz(n, st.one_of(st.dictionaries(CHANNEL, ENTRY, max_size=6), BYTES, ODD), prop)


# ---------------------------------------------------------------------------------------------
# estimator settings
# ---------------------------------------------------------------------------------------------
EST_SETTINGS = {
    "fd-mle": ["noise", "max_iter", "tol", "floor", "correlation_limit", "outputs"],
    "mcmc": ["nwalkers", "noise", "priors", "noise_prior", "start", "ball_scale", "n_tau",
             "max_steps", "check_every", "burn_tau", "thin", "max_draws", "seed", "hdi_prob",
             "outputs", "fdmle", "backend"],
    "ekf": ["propagation", "initial_state", "measurement_noise", "process_noise", "initial_std",
            "biases"],
    "ukf": ["propagation", "initial_state", "measurement_noise", "initial_std"],
}
FIT_DATA = aeframe.get_datasource("simulated-frequency", aircraft="c2", model="rigid",
                                  n_freq=20, noise_relative=0.02, seed=1).load()


@st.composite
def estimator_settings(draw):
    name = draw(st.sampled_from(sorted(EST_SETTINGS)))
    keys = draw(st.lists(st.sampled_from(EST_SETTINGS[name] + ["bogus"]), max_size=3,
                         unique=True))
    return name, {k: draw(ODD) for k in keys}


@pytest.mark.parametrize("n", SIZES)
def test_fuzz_estimator_settings(n):
    model = aeframe.get_model("rigid", "c2")

    def prop(x):
        name, opts = x

        def go():
            est = aeframe.get_estimator(name, **opts)
            est.check_settings()
            if name == "fd-mle":      # fitting is cheap; the other estimators' fits are not
                if isinstance(est.max_iter, int) and est.max_iter > 50:
                    est.max_iter = 50     # tol = 0 with max_iter = 10**20 runs as asked: forever
                est.fit(model, FIT_DATA)
        works_or_aeframe_error("estimator settings (get_estimator + check_settings, fd-mle fit)",
                               go)
    _fuzz(n, estimator_settings(), prop)


# ---------------------------------------------------------------------------------------------
# study specs
# ---------------------------------------------------------------------------------------------
SPEC_DOC = {
    "study": {"name": "fz", "seed": 1, "replicates": 1, "netcdf": False},
    "aircraft": [{"source": "c2", "frequency_scale": [1.0]}],
    "data": [{"label": "sim", "noise": [0.05], "options": {"n_freq": 20, "model": "rigid"}}],
    "models": [{"name": "rigid"}, {"name": "truncated", "options": {"keep": [1]}}],
    "estimators": [{"name": "fd-mle", "settings": {"max_iter": 20}}],
}


@pytest.mark.parametrize("n", SIZES)
def test_fuzz_study_specs(n, tmp_path):
    from aeframe.studies import expand_jobs, load_spec

    def prop(x):
        p = tmp_path / "spec.toml"
        p.write_bytes(x) if isinstance(x, bytes) else p.write_text(to_toml(x))
        works_or_aeframe_error("study spec (load_spec + expand_jobs)",
                               lambda: expand_jobs(load_spec(p)))
    _fuzz(n, st.one_of(mutated(SPEC_DOC, ["study", "data", "options", "settings", "keep",
                                          "replicates", "noise", "frequency_scale"]), BYTES),
          prop)


# ---------------------------------------------------------------------------------------------
# the command line
# ---------------------------------------------------------------------------------------------
def _cli(argv: list[str]) -> tuple[int, str]:
    from aeframe.cli import main
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = main(argv)
        except SystemExit as exc:       # argparse: usage errors exit 2, --help/--version 0
            rc = exc.code if isinstance(exc.code, int) else 1
    return rc, err.getvalue()


WORDS = st.one_of(st.sampled_from(
    ["plugins", "aircraft", "show", "c2", "c3", "plot", "forest", "trace", "study", "criterion",
     "--kind", "model", "--out", "--var", "--check", "--resume", "--report-only", "--force",
     "--executor", "serial", "--workers", "0", "-1", "1", "nan", "inf", "1e400", "--noise",
     "--scales", "--keep", "--model", "--replicates", "--n-freq", "--omega-min", "--omega-max",
     "--hdi-prob", "--help", "", "--", "x.nc", "spec.toml", "/", "ü", "--max-jobs"]),
    st.text(max_size=6))


@st.composite
def argv(draw, tmp: Path):
    cmd = draw(st.sampled_from(["plugins", "aircraft", "plot", "study", "criterion", "table1",
                                "nope", ""]))
    words = draw(st.lists(WORDS, max_size=6))
    if cmd == "criterion":       # keep a valid sweep small: one scale, one replicate
        words += ["--replicates", "1", "--scales", "2.0", "--n-freq", "8"]
    if cmd == "table1":          # computing Table 1 takes seconds: fuzz its argument checks
        f = tmp / "afile"
        f.write_text("")
        words = ["--out", str(f)] + words
    if cmd == "study":
        spec = tmp / "spec.toml"
        spec.write_text(to_toml(draw(mutated(SPEC_DOC, ["study", "data"]))))
        words = [str(spec)] + words
        if "--check" not in words:
            words.append("--check")
    return [c for c in [cmd] if c] + words


@pytest.mark.parametrize("n", SIZES)
def test_fuzz_cli(n, tmp_path):
    def prop(args):
        got: dict[str, Any] = {}

        def call():
            cwd = os.getcwd()
            os.chdir(tmp_path)           # anything a command writes lands in the test's folder
            try:
                got["rc"], got["err"] = _cli(args)
            finally:
                os.chdir(cwd)
        works_or_aeframe_error("command line (aeframe ...)", call)
        if "rc" not in got:              # an escaped exception, recorded in COLLECT mode
            return
        rc, err = got["rc"], got["err"]
        assert rc in (0, 1, 2), (args, rc, err)
        assert "Traceback" not in err, (args, err)
        assert sum("error:" in ln for ln in err.splitlines()) <= 1, (args, err)
    _fuzz(n, argv(tmp_path), prop)
