"""The simulator stays outside the library: drivers, calibration, exploration and recognition never import it.

A session on the simulated cell learns the cell through calibration and what the sensors report, as on a real
one; only the application (``vtac``), the tests and the benchmarks start a simulated cell or read its truth.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ("drivers", "calibration", "exploration", "recognition")


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def test_no_library_module_imports_the_simulator() -> None:
    offenders = []
    for package in LIBRARY:
        for path in sorted((ROOT / package).rglob("*.py")):
            if path.is_relative_to(ROOT / "drivers" / "sim"):
                continue
            simulated = sorted(n for n in _imports(path) if n == "drivers.sim" or n.startswith("drivers.sim."))
            if simulated:
                offenders.append(f"{path.relative_to(ROOT)}: {', '.join(simulated)}")
    assert not offenders, "\n".join(offenders)


def test_no_driver_registry_names_a_simulated_backend() -> None:
    from drivers.arm.config import ArmConfig
    from drivers.camera.config import CameraConfig
    from drivers.skin.config import SkinConfig

    for registry in (ArmConfig.backends, CameraConfig.backends, SkinConfig.backends):
        assert not [entry for entry in registry.values() if entry.startswith("drivers.sim")], registry
