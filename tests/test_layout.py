"""Modules and functions of readable size across the project's packages: no module over 500 lines, no function
over 80 lines but the documented exceptions (one list for the whole project); the project's own modules imported
at module level, but in ``vtac/commands/`` and the documented exceptions (docs/architecture.md)."""

from __future__ import annotations

import ast
from pathlib import Path

from tests.test_import_circles import PACKAGES, ROOT, _modules

MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80
#: functions allowed over MAX_FUNCTION_LINES (whole definition, docstring included), one line of reason each
LONG_FUNCTIONS = {
    "recognition/descriptors/shot.py::shot_descriptor":
        "PCL's four SHOT interpolations in PCL's order: one weight accumulates across them (bit-level parity with pclref)",
}
#: function-local imports of the project's modules outside vtac/commands/ ("path::function -> module"), one line of
#: reason each: an import circle, or a heavy library a light module would otherwise load
LOCAL_IMPORTS = {
    "exploration/grid.py::plan_grid -> recognition.anytime":
        "scikit-learn: only the active order needs it, and every session imports the grid",
    "exploration/session.py::recognise -> recognition.model_io":
        "scikit-learn: a session without a model never loads it",
    "vtac/app/benches.py::calibrate_geometry_on_simulated_bench -> drivers.sim.arm":
        "scipy.signal: the geometry bench only, not the simulated skin or the force rig",
    "vtac/app/report.py::_figures -> recognition.reporting":
        "scikit-learn and rich: the report module stays light until a report is written",
}
#: where a function-local import is the rule: every subcommand module is imported for ``vtac --help``
LAZY_PACKAGE = "vtac/commands/"


def _files() -> list[Path]:
    return sorted(_modules().values())


def test_no_module_over_the_limit() -> None:
    long = {f.relative_to(ROOT).as_posix(): n for f in _files() if (n := len(f.read_text().splitlines())) > MAX_MODULE_LINES}
    assert long == {}


def test_no_function_over_the_limit_but_the_documented_exceptions() -> None:
    long = {}
    for file in _files():
        for node in ast.walk(ast.parse(file.read_text(), str(file))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    long[f"{file.relative_to(ROOT).as_posix()}::{node.name}"] = length
    assert set(long) - set(LONG_FUNCTIONS) == set(), long
    # an exception that no longer applies leaves the list
    assert set(LONG_FUNCTIONS) - set(long) == set()


def test_every_exception_gives_its_reason() -> None:
    assert all(reason.strip() for reason in LONG_FUNCTIONS.values())


def _local_imports(tree: ast.AST, path: str) -> set[str]:
    """``path::function -> module`` of every import of a project module inside a function (but under
    ``if TYPE_CHECKING:``, for annotations only)."""
    found: set[str] = set()
    pending: list[tuple[ast.AST, str | None]] = [(tree, None)]
    while pending:
        node, function = pending.pop()
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and isinstance(child.test, ast.Name) and child.test.id == "TYPE_CHECKING":
                pending.extend((n, function) for n in child.orelse)
                continue
            if function is not None and isinstance(child, ast.Import):
                modules = [alias.name for alias in child.names]
            elif function is not None and isinstance(child, ast.ImportFrom):
                modules = ["." * child.level + (child.module or "")]
            else:
                modules = []
            found.update(f"{path}::{function} -> {m}" for m in modules
                         if m.startswith(".") or m.partition(".")[0] in PACKAGES)
            inner = child.name if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef) else function
            pending.append((child, inner))
    return found


def test_project_modules_imported_at_module_level_but_the_documented_exceptions() -> None:
    local: set[str] = set()
    for file in _files():
        path = file.relative_to(ROOT).as_posix()
        if not path.startswith(LAZY_PACKAGE):
            local |= _local_imports(ast.parse(file.read_text(), str(file)), path)
    assert local - set(LOCAL_IMPORTS) == set(), sorted(local - set(LOCAL_IMPORTS))
    # an exception that no longer applies leaves the list
    assert set(LOCAL_IMPORTS) - local == set()


def test_the_check_finds_a_local_import() -> None:
    source = """
import numpy
from drivers.errors import DeviceError
if TYPE_CHECKING:
    from recognition.geometry import CloudGeometry

def outer():
    import scipy.signal
    from exploration.session import run_session

    class Inner:
        def method(self):
            import vtac.cli
    if TYPE_CHECKING:
        from calibration.model import SkinCalibration
"""
    assert _local_imports(ast.parse(source), "m.py") == {
        "m.py::outer -> exploration.session", "m.py::method -> vtac.cli"}


def test_every_local_import_gives_its_reason() -> None:
    assert all(reason.strip() for reason in LOCAL_IMPORTS.values())
