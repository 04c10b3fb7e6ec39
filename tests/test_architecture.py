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
