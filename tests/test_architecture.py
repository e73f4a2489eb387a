"""The package's shape: no import cycles, no private name used outside its module.

The import graph is built from the source (ast), not by importing it, so a lazy import
inside a function counts like one at the top of a module, and so does an import under
``TYPE_CHECKING``.  An edge ``a -> b`` means module ``a`` names module ``b`` in an import
statement (``import b``, ``from b import x``, or ``from pkg import b`` where ``b`` is a
module of ``pkg``).  The implicit import of a parent package is not an edge: every module
of a package has it, and Python's import system resolves it.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = "sdlcs"

#: Private-looking module names that other modules may import, and why.
ALLOWED_PRIVATE_MODULES = {
    "_version": "holds __version__ alone, so that any module can read it without importing sdlcs/__init__",
}


def _modules() -> dict[str, Path]:
    out = {}
    for f in sorted((SRC / PKG).rglob("*.py")):
        parts = list(f.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES.get(name, Path()).name == "__init__.py"


def _resolve(module: str, node: ast.ImportFrom) -> str:
    """The absolute module name of ``from <node.module> import ...`` written in ``module``."""
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    if not _is_package(module):
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _private_segments(modname: str) -> list[str]:
    return [p for p in modname.split(".")[1:] if _is_private(p) and p not in ALLOWED_PRIVATE_MODULES]


def _analyse() -> tuple[dict[str, set[str]], list[str]]:
    """The import graph over sdlcs modules, and every use of a private name of another module."""
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    bad: list[str] = []
    for mod, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        aliases: dict[str, str] = {}  # local name -> sdlcs module it refers to
        for node in ast.walk(tree):
            where = f"{path.relative_to(SRC)}:{getattr(node, 'lineno', 0)}"
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name == PKG or a.name.startswith(PKG + "."):
                        target = a.name
                        graph[mod].add(target)
                        for seg in _private_segments(target):
                            bad.append(f"{where}: imports the private module {target}")
                        if a.asname:
                            aliases[a.asname] = target
            elif isinstance(node, ast.ImportFrom):
                src = _resolve(mod, node)
                if src != PKG and not src.startswith(PKG + "."):
                    continue
                for seg in _private_segments(src):
                    bad.append(f"{where}: imports from the private module {src}")
                for a in node.names:
                    sub = f"{src}.{a.name}"
                    if sub in MODULES:
                        graph[mod].add(sub)
                        aliases[a.asname or a.name] = sub
                        if _is_private(a.name) and a.name not in ALLOWED_PRIVATE_MODULES:
                            bad.append(f"{where}: imports the private module {sub}")
                    else:
                        graph[mod].add(src)
                        if a.name == "*":
                            continue
                        if _is_private(a.name) and src != mod:
                            bad.append(f"{where}: imports the private name {a.name} from {src}")
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in aliases and _is_private(node.attr)):
                bad.append(f"{path.relative_to(SRC)}:{node.lineno}: uses the private name "
                           f"{aliases[node.value.id]}.{node.attr}")
    for m in graph:
        graph[m] = {t for t in graph[m] if t in MODULES and t != m}
    return graph, bad


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _path_in(comp: list[str], graph: dict[str, set[str]]) -> str:
    """One cycle through the first module of ``comp``, for the message."""
    start, members = comp[0], set(comp)
    prev: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & members):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(prev[path[-1]])
                    return " -> ".join([*reversed(path), start])
                if w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    return ", ".join(comp)


def test_the_graph_sees_lazy_imports():
    graph, _ = _analyse()
    # the CLI imports these only inside functions (sdlcs/__init__ imports its names on first
    # use, by importlib: tests/test_errors_outputs.py checks that each one resolves)
    assert "sdlcs.api" in graph["sdlcs.cli"]
    assert "sdlcs.evaluation.montecarlo" in graph["sdlcs.cli"]


def test_the_checks_catch_a_cycle_and_a_private_name(tmp_path, monkeypatch):
    # the oracle of the two tests below, shown to fail on a small package written here
    pkg = tmp_path / PKG
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from sdlcs.sub import b\n    return b._hidden\n")
    (pkg / "sub" / "b.py").write_text("from .. import a\nfrom ..a import _g\n_hidden = 1\n")
    monkeypatch.setattr(sys.modules[__name__], "SRC", tmp_path)
    monkeypatch.setattr(sys.modules[__name__], "MODULES", _modules())
    graph, bad = _analyse()
    assert _cycles(graph) == [["sdlcs.a", "sdlcs.sub.b"]]
    assert any("private name sdlcs.sub.b._hidden" in b for b in bad)
    assert any("private name _g" in b for b in bad)


def test_no_import_cycles():
    graph, _ = _analyse()
    cycles = _cycles(graph)
    assert not cycles, "import cycles:\n" + "\n".join(_path_in(c, graph) for c in cycles)


def test_no_private_name_is_used_outside_its_module():
    _, bad = _analyse()
    assert not bad, "private names used across modules:\n" + "\n".join(sorted(set(bad)))


@pytest.mark.parametrize("layer,forbidden", [
    ("sdlcs.model", ("sdlcs.formulations", "sdlcs.solvers", "sdlcs.api", "sdlcs.evaluation", "sdlcs.control",
                     "sdlcs.report", "sdlcs.io", "sdlcs.presets", "sdlcs.cli", "sdlcs.plan")),
    ("sdlcs.solvers", ("sdlcs.formulations", "sdlcs.api", "sdlcs.evaluation", "sdlcs.control", "sdlcs.report",
                       "sdlcs.cli", "sdlcs.plan")),
    ("sdlcs.formulations", ("sdlcs.api", "sdlcs.control", "sdlcs.report", "sdlcs.cli", "sdlcs.plan")),
    ("sdlcs.evaluation", ("sdlcs.api", "sdlcs.control", "sdlcs.report", "sdlcs.cli", "sdlcs.formulations")),
    ("sdlcs.control", ("sdlcs.report", "sdlcs.cli")),
    ("sdlcs.report", ("sdlcs.cli",)),
    # Drake models and the Drake replay stand on the model, the evaluation, io and the pipeline
    ("sdlcs.drake", ("sdlcs.formulations", "sdlcs.solvers", "sdlcs.control", "sdlcs.report", "sdlcs.cli",
                     "sdlcs.presets")),
])
def test_no_layer_imports_one_above_it(layer, forbidden):
    graph, _ = _analyse()
    bad = sorted(f"{m} -> {t}" for m, ts in graph.items() if m == layer or m.startswith(layer + ".")
                 for t in ts if any(t == f or t.startswith(f + ".") for f in forbidden))
    assert not bad, f"{layer} imports a layer above it:\n" + "\n".join(bad)


def _top_level_imports(path: Path) -> set[str]:
    """The sdlcs modules a file imports at module level (not inside a function)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def test_only_the_drake_package_imports_it_at_the_top():
    # `import sdlcs` must not need pydrake: the rest of the package reaches sdlcs.drake lazily,
    # where a [system.drake] table or `--simulator drake` asks for it
    bad = sorted(m for m, f in MODULES.items() if not m.startswith("sdlcs.drake")
                 and any(t == "sdlcs.drake" or t.startswith("sdlcs.drake.") or t.startswith("pydrake")
                         for t in _top_level_imports(f)))
    assert not bad, f"modules importing sdlcs.drake or pydrake at the top: {bad}"
    tops = {t for m, f in MODULES.items() if m.startswith("sdlcs.drake") for t in _top_level_imports(f)}
    assert not any(t.startswith("pydrake") for t in tops), "sdlcs.drake imports pydrake at the top of a module"
