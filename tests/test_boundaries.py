"""Package boundaries (DESIGN.md §3): tawe_engine is pure."""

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


def test_nothing_imports_upwards_into_the_engine_from_devices_db_server() -> None:
    for py in (ROOT / "tawe_engine").rglob("*.py"):
        assert not (_modules(py) & {"devices", "db", "server", "tawe_lab", "experiments"}), py
