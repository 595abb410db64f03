"""Package boundaries (DESIGN.md §3, docs/architecture.md): the layers import only the layers
below them, function-local imports included; tawe_engine is pure."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ALLOWED_THIRD_PARTY = {"numpy", "scipy", "filterpy", "numba"}
FORBIDDEN_STDLIB = {
    "socket",
    "sqlite3",
    "subprocess",
    "threading",
    "asyncio",
    "multiprocessing",
    "time",
    "logging",
    "io",
    "shutil",
    "tempfile",
    "pathlib",
    "os",
    "serial",
    "urllib",
    "http",
}
RUNTIME_ONLY = {"time", "asyncio", "multiprocessing", "threading", "os"}
FORBIDDEN_CALLS = {"open", "print", "input"}


def _modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def _calls(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return {n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}


def test_engine_imports_only_numerics_and_itself() -> None:
    import sys

    stdlib = set(sys.stdlib_module_names)
    for py in (ROOT / "tawe_engine").rglob("*.py"):
        in_runtime = "runtime" in py.relative_to(ROOT / "tawe_engine").parts
        for mod in _modules(py):
            if mod in {"tawe_engine", "__future__"}:
                continue
            if mod in stdlib:
                banned = FORBIDDEN_STDLIB - (RUNTIME_ONLY if in_runtime else set())
                assert mod not in banned, f"{py.relative_to(ROOT)} imports {mod}"
            else:
                assert mod in ALLOWED_THIRD_PARTY, f"{py.relative_to(ROOT)} imports {mod}"


def test_engine_does_no_io() -> None:
    for py in (ROOT / "tawe_engine").rglob("*.py"):
        bad = _calls(py) & FORBIDDEN_CALLS
        assert not bad, f"{py.relative_to(ROOT)} calls {bad}"


# bottom to top; each package may import the ones listed for it and nothing above itself
LAYERS = ("tawe_engine", "devices", "db", "tawe_lab", "server", "experiments", "benchmarks", "tawe_cli")
ALLOWED: dict[str, set[str]] = {
    "tawe_engine": set(),
    "devices": {"tawe_engine"},
    "db": {"tawe_engine"},
    "tawe_lab": {"tawe_engine", "devices", "db"},  # scenarios, engines and plants from them, the rig, protocols
    "server": {"tawe_engine", "devices", "db", "tawe_lab"},
    "experiments": {"tawe_engine", "devices", "db", "tawe_lab", "server"},
    "benchmarks": {"tawe_engine", "devices", "db", "tawe_lab", "server", "experiments"},
    "tawe_cli": {"tawe_engine", "devices", "db", "tawe_lab", "server", "experiments", "benchmarks"},  # nothing imports it
}
# a project import inside a function only where it defers a heavy optional dependency
DEFERRED: dict[tuple[str, str], str] = {
    ("tawe_cli/sim.py", "experiments.sim_plot"): "matplotlib, only for `tawe sim --plot`",
    ("tawe_cli/study.py", "experiments.study_plot"): "matplotlib, once a study's cases are done",
}


def _project_imports(path: Path) -> list[tuple[str, bool]]:
    """(module, inside a function) for every import of a project package in ``path``."""
    out: list[tuple[str, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for ch in ast.iter_child_nodes(node):
            inner = in_function or isinstance(ch, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            names: list[str] = []
            if isinstance(ch, ast.Import):
                names = [a.name for a in ch.names]
            elif isinstance(ch, ast.ImportFrom) and ch.module and ch.level == 0:
                names = [ch.module]
            out.extend((n, in_function) for n in names if n.split(".")[0] in LAYERS)
            visit(ch, inner)

    visit(ast.parse(path.read_text(encoding="utf-8")), False)
    return out


def _sources(pkg: str) -> list[Path]:
    return [p for p in (ROOT / pkg).rglob("*.py") if "versions" not in p.parts]


def test_the_layer_table_only_points_down() -> None:
    for i, pkg in enumerate(LAYERS):
        assert ALLOWED[pkg] <= set(LAYERS[:i]), pkg


def test_every_package_imports_only_the_layers_below_it() -> None:
    for pkg in LAYERS:
        for py in _sources(pkg):
            for mod, _ in _project_imports(py):
                top = mod.split(".")[0]
                assert top == pkg or top in ALLOWED[pkg], (
                    f"{py.relative_to(ROOT)} imports {mod} ({pkg} may import {sorted(ALLOWED[pkg])})"
                )


def test_project_imports_are_at_module_level_unless_deferring_a_heavy_dependency() -> None:
    found: set[tuple[str, str]] = set()
    for pkg in LAYERS:
        for py in _sources(pkg):
            rel = str(py.relative_to(ROOT))
            for mod, local in _project_imports(py):
                if local:
                    assert (rel, mod) in DEFERRED, f"{rel}: `import {mod}` inside a function"
                    found.add((rel, mod))
    assert found == set(DEFERRED), f"declared but gone: {set(DEFERRED) - found}"


def test_nothing_imports_the_cli_and_the_examples_are_package_data() -> None:
    for pkg in LAYERS[:-1]:
        for py in _sources(pkg):
            assert not [m for m, _ in _project_imports(py) if m.split(".")[0] == "tawe_cli"], py
    from tawe_lab.example_scenarios import example_names, load_example

    names = example_names()
    assert "active_fixed.toml" in names and len(names) >= 5
    assert (ROOT / "examples").resolve() == (ROOT / "tawe_lab" / "examples").resolve()  # the checkout's link
    assert load_example("passive")["controller"]["kind"] == "iorac"
