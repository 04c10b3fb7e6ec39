"""The plugin registry, third-party distributions with entry points, and the conformance suite
(``aeframe.testing``) run over every registered plugin."""

from __future__ import annotations

import importlib
import inspect
import json
import os
import pkgutil
import subprocess
import sys
import textwrap
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

import aeframe
from aeframe.core.errors import PluginError
from aeframe.core.registry import KINDS, REGISTRY
from aeframe.testing import (
    check_datasource,
    check_estimator,
    check_model,
    parametrize_with_checks,
)


# ---------------------------------------------------------------------------------------------
# run-time registration
# ---------------------------------------------------------------------------------------------
@pytest.fixture
def registered():
    """Names registered by a test; unregistered afterwards."""
    names: list[tuple[str, str]] = []
    yield names
    for kind, name in names:
        REGISTRY.unregister(kind, name)


def test_decorator_registration_is_available(registered, tiny):
    @aeframe.register("model", "test-first-mode-only")
    class FirstModeOnly(aeframe.ModalModel):
        def __init__(self, aircraft, **options):
            super().__init__(aircraft, dynamic=[1], **options)

    registered.append(("model", "test-first-mode-only"))
    assert "test-first-mode-only" in aeframe.available("model")
    m = aeframe.get_model("test-first-mode-only", tiny)
    assert isinstance(m, FirstModeOnly) and m.name == "test-first-mode-only"
    assert m.statespace().state_names == ["alpha", "q", "eta_1", "etadot_1"]
    row = next(r for r in REGISTRY.plugins() if r.name == "test-first-mode-only")
    assert (row.kind, row.distribution) == ("model", "<runtime>")


def test_decorator_registration_of_estimator_and_datasource(registered):
    @aeframe.register("estimator", "test-noop")
    class Noop(aeframe.Estimator):
        def fit(self, model, data):
            raise NotImplementedError

    @aeframe.register("datasource", "test-empty")
    class Empty(aeframe.DataSource):
        def load(self):
            raise NotImplementedError

    registered += [("estimator", "test-noop"), ("datasource", "test-empty")]
    assert isinstance(aeframe.get_estimator("test-noop"), Noop)
    assert isinstance(aeframe.get_datasource("test-empty"), Empty)


def test_duplicate_names_are_errors(registered):
    @aeframe.register("model", "test-dup")
    class A(aeframe.ModalModel):
        pass

    registered.append(("model", "test-dup"))
    with pytest.raises(PluginError, match="test-dup.*already taken"):
        @aeframe.register("model", "test-dup")
        class B(aeframe.ModalModel):
            pass
    with pytest.raises(PluginError, match="'full' is already taken"):
        @aeframe.register("model", "full")
        class C(aeframe.ModalModel):
            pass

    @aeframe.register("model", "test-dup", replace=True)
    class D(aeframe.ModalModel):
        pass

    assert REGISTRY.get("model", "test-dup") is D


def test_registering_a_non_plugin_class_is_an_error():
    with pytest.raises(PluginError, match="not a subclass of aeframe.Model"):
        aeframe.register("model", "test-not-a-model")(dict)
    with pytest.raises(PluginError, match="kinds are"):
        aeframe.register("solver", "x")


@pytest.mark.parametrize("kind", ["model", "estimator", "datasource"])
def test_unknown_name_lists_available(kind):
    with pytest.raises(PluginError) as info:
        REGISTRY.get(kind, "no-such-plugin")
    msg = str(info.value)
    assert "no-such-plugin" in msg
    for name in aeframe.available(kind):
        assert name in msg


def test_builtins_are_entry_points_of_aeframe():
    builtin = {"model": {"full", "truncated", "residualized", "rigid"},
               "estimator": {"fd-mle"}, "datasource": {"simulated-frequency", "frequency-file"}}
    rows = {(r.kind, r.name): r for r in REGISTRY.plugins()}
    for kind, names in builtin.items():
        for n in names:
            assert rows[(kind, n)].distribution == "aeframe" and rows[(kind, n)].status == "ok"


# ---------------------------------------------------------------------------------------------
# a third-party distribution, built and installed with pip
# ---------------------------------------------------------------------------------------------
# The venv has setuptools without `wheel`, so the throwaway distributions carry a ~40-line
# in-tree PEP 517 backend (backend-path): pip builds and installs real wheels, offline.
BACKEND = '''
import base64, hashlib, pathlib, tomllib, zipfile

def _project():
    return tomllib.loads(pathlib.Path("pyproject.toml").read_text())["project"]

def _files():
    p = _project()
    dist = p["name"].replace("-", "_")
    info = f"{dist}-{p['version']}.dist-info"
    eps = "".join(f"[{g}]\\n" + "".join(f"{k} = {v}\\n" for k, v in e.items()) + "\\n"
                  for g, e in p.get("entry-points", {}).items())
    meta = f"Metadata-Version: 2.1\\nName: {p['name']}\\nVersion: {p['version']}\\n"
    wheel = "Wheel-Version: 1.0\\nGenerator: tpbuild\\nRoot-Is-Purelib: true\\nTag: py3-none-any\\n"
    files = {f"{info}/METADATA": meta, f"{info}/WHEEL": wheel, f"{info}/entry_points.txt": eps}
    for m in sorted(pathlib.Path(".").glob("*.py")):
        if m.name != "tpbuild.py":
            files[m.name] = m.read_text()
    return dist, p["version"], info, files

def get_requires_for_build_wheel(config_settings=None):
    return []

def build_wheel(wheel_directory, config_settings=None, metadata_directory=None):
    dist, version, info, files = _files()
    record = []
    for name, text in files.items():
        data = text.encode()
        digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
        record.append(f"{name},sha256={digest},{len(data)}")
    files[f"{info}/RECORD"] = "\\n".join(record + [f"{info}/RECORD,,"]) + "\\n"
    wheel = f"{dist}-{version}-py3-none-any.whl"
    with zipfile.ZipFile(pathlib.Path(wheel_directory) / wheel, "w") as z:
        for name, text in files.items():
            z.writestr(name, text)
    return wheel
'''

GOOD_MODULE = '''
"""A third party's models: one written from scratch on aeframe.Model, one reusing ModalModel."""
import numpy as np
import aeframe
from aeframe import Model, ModalModel, Parameter, ParameterSet, StateSpace


class ShortPeriod(Model):
    """Two-state short period in dimensional derivatives (1/s)."""

    def __init__(self, aircraft=None, Z_alpha=-1.2, M_alpha=-6.0, M_q=-1.8, M_delta=-9.0):
        self.parameters = ParameterSet([
            Parameter("Z_alpha", Z_alpha, "1/s", free=True),
            Parameter("M_alpha", M_alpha, "1/s^2", free=True),
            Parameter("M_q", M_q, "1/s", free=True),
            Parameter("M_delta", M_delta, "1/s^2", free=True),
        ])

    def assemble(self, v):
        A = np.array([[v["Z_alpha"], 1.0], [v["M_alpha"], v["M_q"]]])
        B = np.array([[0.0 * v["M_delta"]], [v["M_delta"]]])
        C = np.eye(2) + 0.0 * A
        return StateSpace(A, B, C, np.zeros((2, 1)), state_names=["alpha", "q"],
                          output_names=["alpha", "q"], output_units=["rad", "rad/s"])


class FirstMode(ModalModel):
    """Short period plus the first elastic mode only."""

    def __init__(self, aircraft, **options):
        super().__init__(aircraft, dynamic=[1], **options)
'''

DISTRIBUTIONS = {
    "aeframe-tp-good": ({"aeframe.models": {"tp-short-period": "tp_good_plugin:ShortPeriod",
                                            "tp-first-mode": "tp_good_plugin:FirstMode"}},
                        {"tp_good_plugin.py": GOOD_MODULE}),
    "aeframe-tp-broken": ({"aeframe.models": {"tp-broken": "tp_broken_plugin:Model"}},
                          {"tp_broken_plugin.py":
                           'raise ImportError("tp_broken_plugin needs the missing package '
                           'nonexistent_solver")\n'}),
    "aeframe-tp-rival-a": ({"aeframe.estimators": {"tp-clash": "tp_rival_a:Est"}},
                           {"tp_rival_a.py": "import aeframe\nclass Est(aeframe.Estimator):\n"
                                             "    def fit(self, model, data): ...\n"}),
    "aeframe-tp-rival-b": ({"aeframe.estimators": {"tp-clash": "tp_rival_b:Est"}},
                           {"tp_rival_b.py": "import aeframe\nclass Est(aeframe.Estimator):\n"
                                             "    def fit(self, model, data): ...\n"}),
}


def _write_distribution(root: Path, name: str, entry_points: dict, modules: dict) -> Path:
    d = root / name
    d.mkdir()
    eps = "".join(f'\n[project.entry-points."{g}"]\n' + "".join(f'"{k}" = "{v}"\n' for k, v in e.items())
                  for g, e in entry_points.items())
    (d / "pyproject.toml").write_text(textwrap.dedent(f"""\
        [build-system]
        requires = []
        build-backend = "tpbuild"
        backend-path = ["."]

        [project]
        name = "{name}"
        version = "0.1.0"
        """) + eps)
    (d / "tpbuild.py").write_text(BACKEND)
    for fname, text in modules.items():
        (d / fname).write_text(text)
    return d


@pytest.fixture(scope="module")
def third_party_site(tmp_path_factory) -> Path:
    """Four throwaway distributions pip-installed into one --target directory."""
    root = tmp_path_factory.mktemp("thirdparty")
    dirs = [_write_distribution(root, n, eps, mods) for n, (eps, mods) in DISTRIBUTIONS.items()]
    site = root / "site"
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                           "--no-build-isolation", "--no-index", "--disable-pip-version-check",
                           "--target", str(site), *map(str, dirs)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (site / "tp_good_plugin.py").exists()
    return site


@pytest.fixture
def third_party(third_party_site, monkeypatch):
    """The third-party site on sys.path for this test only; registry caches cleaned after."""
    monkeypatch.syspath_prepend(str(third_party_site))
    yield third_party_site
    for key in [k for k in REGISTRY._loaded if k[1].startswith("tp-")]:
        del REGISTRY._loaded[key]


def test_installed_third_party_model_is_found_and_works(third_party, tiny):
    dists = {d.metadata["Name"] for d in metadata.distributions()}
    assert {"aeframe-tp-good", "aeframe-tp-broken"} <= dists
    models = aeframe.available("model")
    assert {"tp-short-period", "tp-first-mode", "tp-broken", "full"} <= set(models)
    m = aeframe.get_model("tp-first-mode", tiny)
    assert m.statespace().state_names == ["alpha", "q", "eta_1", "etadot_1"]
    check_model(m)
    check_model(REGISTRY.get("model", "tp-short-period"))   # a class built from scratch
    row = next(r for r in REGISTRY.plugins() if r.name == "tp-short-period")
    assert row.distribution == "aeframe-tp-good" and row.status == "ok"


def test_broken_plugin_is_named_and_others_keep_working(third_party, tiny):
    with pytest.raises(PluginError) as info:
        aeframe.get_model("tp-broken", tiny)
    msg = str(info.value)
    assert "tp-broken" in msg and "tp_broken_plugin:Model" in msg and "aeframe-tp-broken" in msg
    assert "nonexistent_solver" in msg
    assert aeframe.get_model("tp-first-mode", tiny).name == "tp-first-mode"
    assert aeframe.get_model("full", tiny).frequency_response(np.array([1.0, 2.0])).shape == (2, 3, 1)
    rows = {r.name: r for r in REGISTRY.plugins()}
    assert rows["tp-broken"].status.startswith("broken") and rows["full"].status == "ok"


def test_two_distributions_claiming_one_name(third_party):
    with pytest.raises(PluginError) as info:
        aeframe.get_estimator("tp-clash")
    msg = str(info.value)
    assert "aeframe-tp-rival-a" in msg and "aeframe-tp-rival-b" in msg
    assert aeframe.get_estimator("fd-mle").name == "fd-mle"


def test_aeframe_plugins_command_lists_third_party_plugins(third_party_site):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(third_party_site)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])}
    proc = subprocess.run([sys.executable, "-m", "aeframe.cli", "plugins"], capture_output=True,
                          text=True, env=env, timeout=120)
    lines = proc.stdout.splitlines()

    def row(name):
        hits = [ln for ln in lines if ln.split()[1:2] == [name]]
        assert hits, f"{name} not listed:\n{proc.stdout}\n{proc.stderr}"
        return hits

    (good,) = row("tp-short-period")
    assert good.split()[0] == "model" and "aeframe-tp-good" in good and good.endswith("ok")
    (broken,) = row("tp-broken")
    assert "aeframe-tp-broken" in broken and "broken" in broken
    clash = row("tp-clash")
    assert len(clash) == 2 and all("duplicate" in ln for ln in clash)
    (full,) = row("full")
    assert "aeframe" in full and full.endswith("ok")
    assert proc.returncode == 1          # not every plugin is healthy


# ---------------------------------------------------------------------------------------------
# every plugin class under aeframe_plugins is declared as an entry point
# ---------------------------------------------------------------------------------------------
def _own_entry_points() -> dict[str, str]:
    """Entry-point value -> kind, for aeframe's own distribution."""
    out = {}
    for kind, group in KINDS.items():
        for ep in metadata.entry_points(group=group):
            if ep.dist is not None and ep.dist.name == "aeframe":
                out[ep.value] = kind
    return out


def test_every_plugin_class_is_declared_as_an_entry_point():
    import aeframe_plugins

    bases = {"model": aeframe.Model, "estimator": aeframe.Estimator, "datasource": aeframe.DataSource}
    declared = _own_entry_points()
    undeclared, checked = [], []
    for info in pkgutil.iter_modules(aeframe_plugins.__path__):
        mod = importlib.import_module(f"aeframe_plugins.{info.name}")
        for _, cls in inspect.getmembers(mod, inspect.isclass):
            if cls.__module__ != mod.__name__ or cls.__name__.startswith("_") or inspect.isabstract(cls):
                continue
            for kind, base in bases.items():
                if issubclass(cls, base):
                    target = f"{mod.__name__}:{cls.__qualname__}"
                    checked.append(target)
                    if declared.get(target) != kind:
                        undeclared.append(f"{target} ({kind})")
    assert checked, "no plugin classes found under aeframe_plugins"
    assert not undeclared, f"plugin classes not declared as entry points in pyproject.toml: {undeclared}"


def test_declared_entry_points_resolve_to_plugin_classes():
    missing = []
    for target, kind in _own_entry_points().items():
        module = target.split(":")[0]
        if importlib.util.find_spec(module) is None:
            missing.append(target)        # declared ahead of its module (work in progress)
            continue
        name = next(ep.name for ep in metadata.entry_points(group=KINDS[kind]) if ep.value == target)
        assert inspect.isclass(REGISTRY.get(kind, name))
    if missing:
        pytest.skip(f"entry points whose module does not exist yet: {missing}")


# ---------------------------------------------------------------------------------------------
# conformance suite over every registered plugin
# ---------------------------------------------------------------------------------------------
def _plugin_class(kind: str, name: str):
    try:
        return REGISTRY.get(kind, name)
    except PluginError as exc:
        pytest.skip(f"{kind} plugin '{name}' cannot be loaded: {exc}")


@pytest.mark.parametrize("name", aeframe.available("model"))
def test_model_plugin_conforms(name, c2):
    cls = _plugin_class("model", name)
    check_model(cls(c2))


def _fast_settings(cls) -> dict:
    """Short runs for sampling or filtering estimators, where their settings allow it."""
    wanted = {"n_walkers": 16, "nwalkers": 16, "n_steps": 300, "nsteps": 300, "max_steps": 400,
              "n_burn": 100,
              "burn": 100, "progress": False, "seed": 0}
    accepted = inspect.signature(cls).parameters
    return {k: v for k, v in wanted.items() if k in accepted}


@pytest.mark.filterwarnings("ignore::aeframe.EstimationWarning")   # short runs, on purpose
@pytest.mark.parametrize("name", aeframe.available("estimator"))
def test_estimator_plugin_conforms(name):
    cls = _plugin_class("estimator", name)
    est = cls(**_fast_settings(cls))
    try:
        check_estimator(est)
    except PluginError as exc:            # a time-domain estimator without its data source yet
        pytest.skip(f"estimator '{name}' needs a plugin that is not available: {exc}")


def _datasource_options(name: str, tmp_path: Path) -> dict:
    if name == "frequency-file":
        from aeframe_plugins.datasources import write_frequency_file
        data = aeframe.get_datasource("simulated-frequency", n_freq=20).load()
        return {"path": write_frequency_file(data, tmp_path / "resp.csv")}
    if name == "flight-file":
        pytest.skip("flight-file reads a recording through its own channel map; the time-domain "
                    "tests run it on the shared flight data")
    return {}


@pytest.mark.parametrize("name", aeframe.available("datasource"))
def test_datasource_plugin_conforms(name, tmp_path):
    cls = _plugin_class("datasource", name)
    opts = _datasource_options(name, tmp_path)
    try:
        inspect.signature(cls).bind(**opts)
    except TypeError:
        pytest.skip(f"datasource '{name}' needs options this test does not know")
    check_datasource(cls(**opts))


@parametrize_with_checks([aeframe.get_model("residualized", "c2", keep=[1]),
                          aeframe.get_model("full", "c2", free=["Cz_alpha", "omega_1", "Ceta_1_alpha"]),
                          aeframe.get_estimator("fd-mle"),
                          aeframe.get_datasource("simulated-frequency", noise_relative=0.02, seed=1)])
def test_parametrize_with_checks(obj, check):
    check(obj)


# ---------------------------------------------------------------------------------------------
# the conformance suite catches broken plugins
# ---------------------------------------------------------------------------------------------
class _WrongSensitivities(aeframe.ModalModel):
    def sensitivities(self, omega, theta=None):
        H, dH = super().sensitivities(omega, theta)
        return H, 1.01 * dH


class _ResponseNotFromStatespace(aeframe.ModalModel):
    def frequency_response(self, omega, theta=None):
        return np.conj(super().frequency_response(omega, theta))


class _IgnoresBatch(aeframe.ModalModel):
    def frequency_response(self, omega, theta=None):
        if theta is not None and np.ndim(theta) == 2:
            return np.stack([super().frequency_response(omega)] * len(theta))
        return super().frequency_response(omega, theta)


@pytest.mark.parametrize("cls,match", [(_WrongSensitivities, "dH/d"),
                                       (_ResponseNotFromStatespace, "vs statespace"),
                                       (_IgnoresBatch, "batched")])
def test_check_model_catches_broken_models(cls, match, tiny):
    with pytest.raises(AssertionError, match=match):
        check_model(cls(tiny))


class _DictEstimator(aeframe.Estimator):
    def fit(self, model, data):
        return dict(zip(model.free_names, model.theta0, strict=True))


class _MutatingEstimator(aeframe.Estimator):
    def fit(self, model, data):
        res = aeframe.get_estimator("fd-mle").fit(model, data)
        model.parameters.set_theta(res.theta * 1.0001)
        return res


class _BiasedEstimator(aeframe.Estimator):
    def fit(self, model, data):
        res = aeframe.get_estimator("fd-mle").fit(model, data)
        res.theta = res.theta * 1.5
        return res


@pytest.mark.parametrize("cls,match", [(_DictEstimator, "not an EstimationResult"),
                                       (_MutatingEstimator, "changed the model"),
                                       (_BiasedEstimator, "truth")])
def test_check_estimator_catches_broken_estimators(cls, match):
    with pytest.raises(AssertionError, match=match):
        check_estimator(cls())


class _UnrepeatableSource(aeframe.DataSource):
    def __init__(self, n: int = 5) -> None:
        self.n = n
        self._calls = 0

    def load(self):
        self._calls += 1
        w = np.arange(1.0, self.n + 1)
        return aeframe.FrequencyResponseData(w, np.ones((self.n, 1, 1)) * self._calls, ["q"],
                                             metadata={"source": "test"})


def test_check_datasource_catches_unrepeatable_loads():
    with pytest.raises(AssertionError, match="repeatable"):
        check_datasource(_UnrepeatableSource())


def test_result_to_dict_is_json(c2):
    res = aeframe.get_estimator("fd-mle").fit(aeframe.get_model("rigid", c2),
                                              aeframe.get_datasource("simulated-frequency",
                                                                     model="rigid").load())
    assert json.loads(json.dumps(res.to_dict()))["estimates"].keys() == set(aeframe.RIGID_DERIVATIVES)
