"""Modules and functions of readable size across the project's packages: no module over 500 lines, no function
over 80 lines but the documented exceptions (one list for the whole project)."""

from __future__ import annotations

import ast
from pathlib import Path

from tests.test_import_circles import ROOT, _modules

MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80
#: functions allowed over MAX_FUNCTION_LINES (whole definition, docstring included), one line of reason each
LONG_FUNCTIONS = {
    "recognition/descriptors/shot.py::shot_descriptor":
        "PCL's four SHOT interpolations in PCL's order: one weight accumulates across them (bit-level parity with pclref)",
}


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
