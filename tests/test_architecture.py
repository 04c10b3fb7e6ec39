"""The layer rule of ``src/aeframe`` (declared once in :mod:`aeframe._layers`), checked by reading
every module's imports with ``ast`` — function-level imports included, ``if TYPE_CHECKING:``
blocks excluded (annotations only)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from aeframe._layers import BASE, LAYERS, TOP

SRC = Path(__file__).resolve().parents[1] / "src" / "aeframe"


def _module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or \
        (isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(path: Path) -> set[str]:
    """Absolute names of the aeframe modules ``path`` imports (at any depth)."""
    mod = _module_name(path)
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for c in child.orelse:
                    visit(c)
                continue
            if isinstance(child, ast.ImportFrom):
                if child.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - child.level + 1]
                    target = ".".join(base + ([child.module] if child.module else []))
                else:
                    target = child.module or ""
                if target.split(".")[0] == "aeframe":
                    # "from . import x" imports the submodule x if there is one
                    for a in child.names:
                        sub = f"{target}.{a.name}"
                        out.add(sub if _exists(sub) else target)
            elif isinstance(child, ast.Import):
                out.update(a.name for a in child.names if a.name.split(".")[0] == "aeframe")
            visit(child)

    visit(ast.parse(path.read_text("utf-8")))
    out.discard(mod)
    return out


def _exists(name: str) -> bool:
    p = SRC.parent.joinpath(*name.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _layer(mod: str) -> int:
    """Index in LAYERS; the top (facade, testing, compat) is above every layer."""
    parts = mod.split(".")
    if mod in BASE:
        return -1
    if len(parts) == 1 or parts[1] in TOP:
        return len(LAYERS)
    if parts[1] not in LAYERS:
        raise AssertionError(f"{mod} is in no declared layer: add its subpackage to "
                             "aeframe._layers.LAYERS or move it into one")
    return LAYERS.index(parts[1])


MODULES = {_module_name(p): p for p in SRC.rglob("*.py")}
GRAPH = {m: _imports(p) for m, p in MODULES.items()}


@pytest.mark.parametrize("mod", sorted(MODULES))
def test_no_import_from_a_higher_layer(mod):
    up = sorted(t for t in GRAPH[mod] if _layer(t) > _layer(mod))
    assert not up, f"{mod} (layer {_layer(mod)}) imports higher layers: {up}"


def test_no_import_circles():
    # a package's __init__ re-exporting its own modules is not a circle: drop edges from a
    # package to its submodules (importing a submodule always runs its package first)
    g = {m: {t for t in ts if not t.startswith(m + ".")} for m, ts in GRAPH.items()}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def dfs(m: str, stack: list[str]) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(g.get(m, ())):
            if t not in g:
                continue
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                dfs(t, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            dfs(m, [])
    # the facade imports everything and every module's package import runs it first: ignore it
    cycles = [c for c in cycles if "aeframe" not in c]
    assert not cycles, f"import circles: {cycles}"


def test_lti_knows_no_aircraft():
    for mod, deps in GRAPH.items():
        if mod.startswith("aeframe.lti"):
            assert not deps - {t for t in deps if t.startswith("aeframe.lti") or t in BASE}, \
                (mod, deps)
            text = MODULES[mod].read_text("utf-8")
            for word in ("alpha", "a_z", "delta", "aircraft"):
                assert f'"{word}"' not in text, f"{mod} names the aircraft channel {word!r}"


def test_base_modules_import_nothing_from_aeframe():
    for mod in BASE:
        assert not GRAPH[mod], f"{mod} is declared beneath every layer but imports {GRAPH[mod]}"


def test_module_sizes():
    """No module over ~600 lines unless its docstring says it is one idea."""
    for mod, p in MODULES.items():
        n = len(p.read_text("utf-8").splitlines())
        if n > 650:
            doc = ast.get_docstring(ast.parse(p.read_text("utf-8"))) or ""
            assert "one idea" in doc, f"{mod} has {n} lines: split it or say why it is one idea"


# ---------------------------------------------------------------------------------------------
# sizes and plugin hygiene (issue 19): src/ and plugins/ together
# ---------------------------------------------------------------------------------------------

PLUGINS = SRC.parents[1] / "plugins" / "aeframe_plugins"
MAX_FUNCTION_LINES = 150
MAX_PLUGIN_MODULE_LINES = 400

#: functions over MAX_FUNCTION_LINES, with their length as a ceiling (they may shrink, not
#: grow); emptied by issue 19's refactor (assemble_structure was split into its dynamics,
#: outputs and measured-variable parts) -- keep it empty
FUNCTION_ALLOW: dict[str, int] = {}
#: plugin modules over MAX_PLUGIN_MODULE_LINES (ceilings); emptied by issue 19 -- keep it empty
MODULE_ALLOW: dict[str, int] = {}
#: (importing plugin, imported plugin or private aeframe name) today -- to be emptied by issue
#: 19's refactor
IMPORT_ALLOW: set[tuple[str, str]] = set()


def _rel(p: Path) -> str:
    return p.relative_to(SRC.parents[1]).as_posix()


def _functions(path: Path):
    """``(qualified name, lines)`` of every function and method (nested ones included)."""
    def walk(node: ast.AST, prefix: str):
        for ch in ast.iter_child_nodes(node):
            if isinstance(ch, ast.FunctionDef | ast.AsyncFunctionDef):
                q = f"{prefix}{ch.name}"
                yield q, ch.end_lineno - ch.lineno + 1
                yield from walk(ch, q + ".")
            elif isinstance(ch, ast.ClassDef):
                yield from walk(ch, f"{prefix}{ch.name}.")
            else:
                yield from walk(ch, prefix)
    yield from walk(ast.parse(path.read_text("utf-8")), "")


CODE = sorted([*SRC.rglob("*.py"), *PLUGINS.rglob("*.py")])


def test_no_function_over_150_lines():
    too_long = {}
    for p in CODE:
        for q, n in _functions(p):
            key = f"{_rel(p)}::{q}"
            if n > FUNCTION_ALLOW.get(key, MAX_FUNCTION_LINES):
                too_long[key] = n
    assert not too_long, (f"functions over {MAX_FUNCTION_LINES} lines (or grown past their "
                          f"FUNCTION_ALLOW ceiling): {too_long}")


def test_no_plugin_module_over_400_lines():
    too_long = {}
    for p in PLUGINS.rglob("*.py"):
        n = len(p.read_text("utf-8").splitlines())
        if n > MODULE_ALLOW.get(_rel(p), MAX_PLUGIN_MODULE_LINES):
            too_long[_rel(p)] = n
    assert not too_long, f"plugin modules over {MAX_PLUGIN_MODULE_LINES} lines: {too_long}"


def _plugin_of(path: Path) -> str:
    """A plugin is a top-level module or subpackage of aeframe_plugins."""
    return path.relative_to(PLUGINS).with_suffix("").parts[0]


def _plugin_imports(path: Path, text: str | None = None) -> set[str]:
    """Other plugins and private aeframe names that the plugin file ``path`` (its source
    ``text``, default read from it) imports; dunders are public."""
    own = _plugin_of(path)
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text("utf-8") if text is None else text)):
        if isinstance(node, ast.ImportFrom):
            if node.level:      # relative: inside the plugin's own package, or a sibling module
                pkg = path.relative_to(PLUGINS).parent.parts
                base = list(pkg[: len(pkg) - node.level + 1])
                target = ".".join(["aeframe_plugins", *base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            mods = [target] if node.module or not node.level else \
                [f"{target}.{a.name}" for a in node.names]
            names = [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            mods, names = [a.name for a in node.names], []
        else:
            continue
        for m in mods:
            parts = m.split(".")
            if parts[0] == "aeframe_plugins" and len(parts) > 1 and parts[1] != own:
                out.add(m)
                out.update(f"{m}.{n}" for n in names if n.startswith("_") and not n.startswith("__"))
            if parts[0] == "aeframe":
                private = [c for c in parts[1:] if c.startswith("_") and not c.startswith("__")]
                out.update([m] if private else [])
                out.update(f"{m}.{n}" for n in names if n.startswith("_") and not n.startswith("__"))
    return out


def test_plugins_import_no_plugin_and_no_private_aeframe_name():
    bad = {}
    for p in sorted(PLUGINS.rglob("*.py")):
        found = {t for t in _plugin_imports(p) if (_plugin_of(p), t) not in IMPORT_ALLOW}
        if found:
            bad[_rel(p)] = sorted(found)
    assert not bad, f"plugins must compose public aeframe parts only: {bad}"


def test_the_hygiene_checks_see_what_they_are_meant_to_see(tmp_path):
    """The checks themselves, on a made-up plugin: another plugin, a private aeframe name and a
    private module are found; the own package, dunders and public names are not."""
    probe = PLUGINS / "probe" / "part.py"      # a plugin package "probe" (never written)
    text = ("from aeframe_plugins.fdmle import x\nfrom aeframe.core.data import _check_grid, "
            "frequency_grid\nfrom aeframe import __version__\nimport aeframe._layers\n"
            "from .other import _y\nfrom aeframe_plugins.probe.other import z\n")
    assert _plugin_imports(probe, text) == {"aeframe_plugins.fdmle",
                                            "aeframe.core.data._check_grid", "aeframe._layers"}
    f = tmp_path / "f.py"
    f.write_text("class K:\n    def m(self):\n        def inner():\n            pass\n" + "\n" * 3
                 + "        return 1\n", "utf-8")
    assert dict(_functions(f)) == {"K.m": 7, "K.m.inner": 2}


def test_no_import_circles_even_in_annotations():
    """No circle among aeframe modules counting ``if TYPE_CHECKING:`` imports too (a circle in
    the annotations is still two modules that each need the other)."""
    def all_imports(path: Path) -> set[str]:
        mod = _module_name(path)
        pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        out = set()
        for node in ast.walk(ast.parse(path.read_text("utf-8"))):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                if target.split(".")[0] == "aeframe":
                    for a in node.names:
                        sub = f"{target}.{a.name}"
                        out.add(sub if _exists(sub) else target)
            elif isinstance(node, ast.Import):
                out.update(a.name for a in node.names if a.name.split(".")[0] == "aeframe")
        out.discard(mod)
        return out

    g = {m: {t for t in all_imports(p) if not t.startswith(m + ".") and t != "aeframe"}
         for m, p in MODULES.items() if m != "aeframe"}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def dfs(m: str, stack: list[str]) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(g.get(m, ())):
            if t not in g:
                continue
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                dfs(t, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            dfs(m, [])
    assert not cycles, f"import circles: {cycles}"
