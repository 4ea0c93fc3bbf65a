"""The package layout is the architecture: import directions, no cycles, no grouping by underscore.

Read from the modules' source (every import, also inside functions and under ``TYPE_CHECKING``), so the
house stays the way ``README.md`` "Code layout" draws it.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from pathlib import Path

import pytest

import slope_daemon

PKG = "slope_daemon"
SRC = Path(slope_daemon.__file__).resolve().parent
TESTS = Path(__file__).resolve().parent

# A row imports only rows above it (or its own row). Each name is a top-level module or a subpackage.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("", "errors", "records", "units"),  # "" is the package itself (__version__)
    ("config", "files", "outputs", "schema", "resources", "logsetup"),
    ("canio",),
    ("estimation",),
    ("pipeline",),
    ("service",),
    ("sim",),
    ("calibration",),
    ("tools",),
    ("bench",),
    ("commands", "cliargs"),
    ("cli",),
)
RANK = {name: i for i, row in enumerate(LAYERS) for name in row}
# What a package may not import although it sits below it: the estimator is pure, the simulator is the
# independent truth (it must not share the estimator's or the pipeline's code).
FORBIDDEN: Mapping[str, tuple[str, ...]] = {
    "estimation": ("canio", "can", "cantools", "logging", "time", "socket", "threading", "os", "pathlib",
                   "io"),
    "sim": ("canio", "estimation", "pipeline", "service", "calibration", "tools", "bench", "config"),
}


def module_files(root: Path = SRC) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def imports_of(name: str, path: Path, modules: Iterable[str]) -> set[str]:
    """Every module ``name`` imports (ours resolved to modules where the name is one; others top-level)."""
    known = set(modules)
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            subs = [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in known]
            out.update(subs or [mod])
    return out


def layer(module: str) -> str:
    """The row key of one of our modules: its subpackage or top-level module ("" for the package)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def violations(graph: Mapping[str, set[str]]) -> list[str]:
    """Every import that points up the table, crosses a forbidden line, or closes a cycle."""
    found = []
    for mod, deps in sorted(graph.items()):
        row = layer(mod)
        for dep in sorted(deps):
            top = dep.split(".")[0]
            if top == PKG:
                dep_row = layer(dep)
                if RANK[dep_row] > RANK[row]:
                    found.append(f"{mod} imports {dep}: a lower row imports a higher one")
                if dep_row in FORBIDDEN.get(row, ()):
                    found.append(f"{mod} imports {dep}: {row}/ must not import {dep_row}/")
            elif top in FORBIDDEN.get(row, ()):
                found.append(f"{mod} imports {dep}: {row}/ must not import {top}")
    found += [f"import cycle: {' -> '.join(c)}" for c in cycles(graph)]
    return found


def cycles(graph: Mapping[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component of more than one module (Tarjan), or a self-import."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in graph:
                continue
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
            if len(comp) > 1 or v in graph.get(v, ()):
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def package_graph() -> dict[str, set[str]]:
    files = module_files()
    return {name: {d for d in imports_of(name, path, files) if d != name} for name, path in files.items()}


def test_every_module_sits_in_a_row() -> None:
    unknown = sorted({layer(m) for m in module_files()} - set(RANK))
    assert not unknown, f"modules outside the layer table (add them to LAYERS and README): {unknown}"


def test_imports_follow_the_table_and_close_no_cycle() -> None:
    assert violations(package_graph()) == []


def test_no_underscore_modules_as_grouping() -> None:
    bad = [m for m in module_files() if m.split(".")[-1].startswith("_") and m.split(".")[-1] != "__main__"]
    assert bad == []


def test_tests_mirror_the_packages() -> None:
    packages = {p.name for p in SRC.iterdir() if (p / "__init__.py").is_file()}
    tiers = {"vcan", "systemd", "fuzz", "figures", "data"}  # test tiers and data, not mirrors of a package
    folders = {p.name for p in TESTS.iterdir() if p.is_dir() and not p.name.startswith((".", "__"))}
    stray = sorted(folders - tiers - packages)
    assert not stray, f"test folders that mirror no package: {stray}"
    assert packages <= folders, f"packages without a test folder: {sorted(packages - folders)}"


@pytest.mark.parametrize(("graph", "expected"), [
    ({"slope_daemon.canio.decode": {"slope_daemon.pipeline.core"}, "slope_daemon.pipeline.core": set()},
     "a lower row imports a higher one"),
    ({"slope_daemon.estimation.kalman": {"can"}}, "must not import can"),
    ({"slope_daemon.estimation.kalman": {"slope_daemon.canio.dbc"}, "slope_daemon.canio.dbc": set()},
     "must not import canio"),
    ({"slope_daemon.sim.core": {"slope_daemon.estimation.prefilter"},
      "slope_daemon.estimation.prefilter": set()},
     "must not import estimation"),
    ({"slope_daemon.pipeline.a": {"slope_daemon.pipeline.b"},
      "slope_daemon.pipeline.b": {"slope_daemon.pipeline.a"}},
     "import cycle: slope_daemon.pipeline.a -> slope_daemon.pipeline.b"),
])
def test_the_checker_finds_each_kind_of_violation(graph: dict[str, set[str]], expected: str) -> None:
    found = violations(graph)
    assert any(expected in v for v in found), found


def test_the_checker_reads_imports_in_functions_and_type_checking(tmp_path: Path) -> None:
    src = tmp_path / "slope_daemon" / "pipeline"
    src.mkdir(parents=True)
    (src / "__init__.py").write_text("")
    (src / "m.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..tools import replay\n"
        "def f():\n    from . import n\n")
    (src / "n.py").write_text("")
    files = module_files(tmp_path / "slope_daemon")
    deps = imports_of("slope_daemon.pipeline.m", src / "m.py", files)
    assert {"slope_daemon.tools", "slope_daemon.pipeline.n"} <= deps
