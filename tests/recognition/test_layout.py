"""The shape of the recognition package: imports point down, no import circle, modules and functions of readable size."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = "recognition"
#: packages of the project; recognition may import only ``outputs`` of them (docs/architecture.md)
PROJECT = {"outputs", "drivers", "calibration", "recognition", "exploration", "vtac"}
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80
#: functions allowed over MAX_FUNCTION_LINES (whole definition, docstring included), one line of reason each
LONG_FUNCTIONS = {
    "recognition/descriptors/shot.py::shot_descriptor":
        "PCL's four SHOT interpolations in PCL's order: one weight accumulates across them (bit-level parity with pclref)",
}


def _modules() -> dict[str, Path]:
    modules = {}
    for file in sorted((ROOT / PACKAGE).rglob("*.py")):
        parts = list(file.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = file
    return modules


def _imported(file: Path, module: str) -> set[str]:
    """Every module name ``file`` imports, function-local imports included (they are dependencies too)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(file.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                package = module.split(".") if file.name == "__init__.py" else module.split(".")[:-1]
                base = ".".join(package[: len(package) - node.level + 1] + ([base] if base else []))
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)
    return names


def _graph() -> dict[str, set[str]]:
    modules = _modules()

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for module, file in modules.items():
        targets = {resolve(name) for name in _imported(file, module) if name.split(".")[0] == PACKAGE}
        graph[module] = {t for t in targets if t is not None and t != module}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_recognition_imports_no_other_package_but_outputs() -> None:
    for module, file in _modules().items():
        others = {name.split(".")[0] for name in _imported(file, module)} & PROJECT - {PACKAGE, "outputs"}
        assert not others, (module, others)


def test_no_import_circle_between_files() -> None:
    assert _cycles(_graph()) == []


def test_the_cycle_finder_finds_a_circle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_module_over_the_limit() -> None:
    long = {str(f.relative_to(ROOT)): n for f in _modules().values() if (n := len(f.read_text().splitlines())) > MAX_MODULE_LINES}
    assert long == {}


def test_no_function_over_the_limit_but_the_documented_exceptions() -> None:
    long = {}
    for file in _modules().values():
        for node in ast.walk(ast.parse(file.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    long[f"{file.relative_to(ROOT).as_posix()}::{node.name}"] = length
    assert set(long) - set(LONG_FUNCTIONS) == set(), long
    # an exception that no longer applies leaves the list
    assert set(LONG_FUNCTIONS) - set(long) == set()
