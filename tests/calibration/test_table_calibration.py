"""Table calibration: the bare simulated table touched through the real skin driver, and the cell calibration file."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calibration.cell import CellCalibration, CellMismatchError, TablePlane, fit_table_plane
from calibration.errors import CalibrationFormatError, InsufficientDataError, SerialMismatchError, UnsupportedVersionError
from calibration.table import calibrate_table
from outputs import OutputExistsError

THREE_POINTS = [(0.45, -0.14), (0.65, -0.14), (0.55, 0.14)]


@pytest.fixture(scope="module")
def raised_table() -> tuple[object, float, str]:
    """A table calibration on a simulated table 4.2 mm above the base origin, which the procedure is not told."""
    from drivers.sim.world import World
    from vtac.app.cell import simulated_devices

    height = 0.0042
    with simulated_devices(world=World(table_height=height), seed=3) as devices:
        result = calibrate_table(devices.arm, devices.skin, None, THREE_POINTS, expected_height_m=0.0)
        serial = devices.skin.identify().serial_number
    return result, height, serial


def test_the_plane_is_where_the_pads_meet_the_table_unloaded(raised_table) -> None:
    result, height, _ = raised_table
    plane = result.plane
    assert plane.touches == 3 and len(result.touches) == 3
    # Targets: within 0.2 mm and 0.05 degrees. The contact points themselves sit 0.4-1.1 mm below the top
    # (pad compression): a fit that did not extrapolate to zero force would miss by that much.
    assert abs(float(plane.height_at(0.55, 0.0)) - height) < 0.2e-3
    assert plane.tilt_deg < 0.05
    assert plane.residual_rms_m < 0.05e-3
    # Every touch fitted most of the 36 modules, at the touch's place.
    for touch, (x, y) in zip(result.touches, THREE_POINTS, strict=True):
        assert len(touch.points) >= 30
        np.testing.assert_allclose(touch.points[:, :2].mean(axis=0), (x, y), atol=2e-3)


def test_too_few_or_collinear_touch_points_are_refused_before_any_motion() -> None:
    class NoArm:
        def __getattr__(self, name: str) -> object:
            raise AssertionError(f"the arm was used ({name})")

    from calibration.table import TableCalibration

    procedure = TableCalibration(NoArm(), lambda: np.zeros((36, 3)), np.zeros((36, 3)))  # type: ignore[arg-type]
    with pytest.raises(InsufficientDataError, match="at least 3"):
        procedure.run([(0.5, 0.0), (0.6, 0.0)])
    with pytest.raises(InsufficientDataError, match="collinear"):
        procedure.run([(0.5, 0.0), (0.6, 0.0), (0.7, 0.0)])


def test_a_touch_onto_an_object_is_refused() -> None:
    """A tape roll under the skin at one touch: its points lie 12 mm off the plane of the others."""
    from drivers.sim.catalog import builtin_object
    from drivers.sim.world import World
    from vtac.app.cell import simulated_devices

    world = World(table_height=0.0)
    world.add(builtin_object("small_tape"), (0.45, -0.14), 0.0)
    refused = pytest.raises(InsufficientDataError, match=r"\(0.450, -0.140\) m lies [0-9.]+ mm off the plane")
    with simulated_devices(world=world, seed=3) as devices, refused:
        calibrate_table(devices.arm, devices.skin, None, THREE_POINTS)


def test_cell_calibration_round_trip_and_refusals(tmp_path: Path, raised_table) -> None:
    result, _, serial = raised_table
    path = CellCalibration("sim", serial).with_table(result.plane).save(tmp_path / "cell.json")
    loaded = CellCalibration.load(path, expected_cell="sim", expected_skin=serial)
    assert loaded.table is not None
    np.testing.assert_allclose(loaded.table.normal, result.plane.normal, atol=1e-12)
    assert loaded.table.offset == pytest.approx(result.plane.offset, abs=1e-12)
    with pytest.raises(SerialMismatchError, match=f"{serial}.*SK-00000001"):
        CellCalibration.load(path, expected_skin="SK-00000001")
    with pytest.raises(CellMismatchError, match="'sim'.*'fri:0.0.0.0:49938'"):
        CellCalibration.load(path, expected_cell="fri:0.0.0.0:49938")
    with pytest.raises(OutputExistsError):
        CellCalibration("sim", serial).save(path)
    data = json.loads(path.read_text())
    data["version"] = 9
    (tmp_path / "future.json").write_text(json.dumps(data))
    with pytest.raises(UnsupportedVersionError, match="version 9"):
        CellCalibration.load(tmp_path / "future.json")
    data["version"], data["table"]["normal"] = 1, [1.0, 0.0, 0.0]
    (tmp_path / "wall.json").write_text(json.dumps(data))
    with pytest.raises(CalibrationFormatError, match="not upward"):
        CellCalibration.load(tmp_path / "wall.json")
    (tmp_path / "skin.json").write_text(json.dumps({"format": "vtac-skin-calibration", "version": 1}))
    with pytest.raises(CalibrationFormatError, match="not a cell calibration"):
        CellCalibration.load(tmp_path / "skin.json")


def test_plane_fit_recovers_a_tilted_plane() -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.2, 0.2, (200, 2))
    tilt = np.radians(0.3)
    z = 0.01 + np.tan(tilt) * xy[:, 0]
    plane = fit_table_plane(np.column_stack([xy, z]), touches=4)
    assert isinstance(plane, TablePlane) and plane.tilt_deg == pytest.approx(0.3, abs=1e-9)
    assert float(plane.height_at(0.1, 0.05)) == pytest.approx(0.01 + np.tan(tilt) * 0.1, abs=1e-12)


def test_cli_writes_the_cell_calibration_and_refuses_bad_input(tmp_path: Path) -> None:
    out = tmp_path / "cell.json"
    vtac = [sys.executable, "-m", "vtac", "calibrate", "table"]
    two = ["--at", "0.45", "-0.14", "--at", "0.65", "-0.14"]
    bad = subprocess.run([*vtac, "-o", str(out), *two], capture_output=True, text=True)
    assert bad.returncode == 2 and "three or more" in bad.stderr and "Traceback" not in bad.stderr and not out.exists()
    done = subprocess.run(
        [*vtac, "-o", str(out), *two, "--at", "0.55", "0.14", "--sim-table-height", "0.002", "--sim-exact", "--json"],
        capture_output=True, text=True,
    )
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["touches"] == 3 and abs(summary["height_error_mm"]) < 0.2 and summary["tilt_deg"] < 0.05
    assert CellCalibration.load(out).table is not None
    # Again on the same cell and skin: the file is updated in place (its other parts would be kept).
    again = subprocess.run([*vtac, "-o", str(out), *two, "--at", "0.55", "0.14", "--json"], capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    # With another skin (the simulated skin of another seed): refused before any motion, naming both, file kept.
    before = out.read_bytes()
    other = subprocess.run([*vtac, "-o", str(out), "--seed", "1"], capture_output=True, text=True)
    assert other.returncode == 2 and "SK-5C000000" in other.stderr and "SK-5C000001" in other.stderr
    assert out.read_bytes() == before

