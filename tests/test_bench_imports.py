"""The benchmarks run by hand (bench/), so CI does not run them: it checks that what they import from the
project still exists (a module moved or a name renamed breaks a benchmark silently otherwise)."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = {"outputs", "drivers", "calibration", "exploration", "recognition", "vtac"}


def _project_imports(path: Path) -> list[tuple[str, str | None]]:
    found: list[tuple[str, str | None]] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and node.module.split(".")[0] in PROJECT:
            found.extend((node.module, alias.name) for alias in node.names)
        elif isinstance(node, ast.Import):
            found.extend((alias.name, None) for alias in node.names if alias.name.split(".")[0] in PROJECT)
    return found


@pytest.mark.parametrize("script", sorted(p.name for p in (ROOT / "bench").glob("*.py")))
def test_what_a_benchmark_imports_from_the_project_exists(script: str) -> None:
    missing = []
    for module_name, name in _project_imports(ROOT / "bench" / script):
        module = importlib.import_module(module_name)
        if name is not None and not hasattr(module, name):
            try:
                importlib.import_module(f"{module_name}.{name}")
            except ImportError:
                missing.append(f"{module_name}.{name}")
    assert missing == []


def test_the_check_sees_a_missing_name(tmp_path: Path) -> None:
    script = tmp_path / "b.py"
    script.write_text("def f():\n    from drivers.sim.catalog import no_such_name\n")
    (module, name), = _project_imports(script)
    assert (module, name) == ("drivers.sim.catalog", "no_such_name")
    assert not hasattr(importlib.import_module(module), name)


def test_the_exploration_benchmark_replaces_what_the_session_looks_up() -> None:
    # bench/exploration.py times the standard messages by replacing ViewFeed and finish_view in the
    # session's module; a session that bound them elsewhere would write view.mcap untimed.
    import exploration.session
    import exploration.viewlog

    text = (ROOT / "bench" / "exploration.py").read_text()
    assert "session.ViewFeed" in text and "session.finish_view" in text
    assert exploration.session.ViewFeed is exploration.viewlog.ViewFeed
    assert exploration.session.finish_view is exploration.viewlog.finish_view
    source = Path(exploration.session.__file__).read_text()
    assert "ViewFeed(" in source and "finish_view(" in source
