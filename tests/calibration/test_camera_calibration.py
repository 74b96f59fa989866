"""Camera calibration: a ball seen by the simulated camera and touched through the real skin driver."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calibration.camera import ball_in_camera, fit_sphere, pose_difference
from calibration.cell import CellCalibration

VTAC = [sys.executable, "-m", "vtac", "calibrate"]


def test_fit_sphere_recovers_the_centre_of_a_noisy_cap() -> None:
    rng = np.random.default_rng(1)
    centre, radius = np.array([0.1, -0.05, 0.7]), 0.04
    # The cap a camera at the origin sees: directions within 60 degrees of the one towards the camera.
    towards = -centre / np.linalg.norm(centre)
    directions = rng.normal(size=(4000, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    directions = directions[directions @ towards > 0.5]
    points = centre + radius * directions + rng.normal(scale=0.001, size=(len(directions), 3))
    found, rms = ball_in_camera(points, radius)
    assert np.linalg.norm(found - centre) < 0.3e-3 and rms == pytest.approx(0.001, rel=0.2)
    # A wrong radius is not absorbed: the centre moves away from the camera by about the difference (more,
    # on a cap: 6.2 mm for 5 mm on this 60-degree one).
    shifted, _ = fit_sphere(points, radius + 0.005, found)
    assert -0.008 < (shifted - centre) @ towards < -0.005


def test_pose_difference() -> None:
    T = np.eye(4)
    U = np.eye(4)
    U[:3, 3] = [0.003, 0.004, 0.0]
    angle = np.radians(2.0)
    U[:3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    mm, deg = pose_difference(T, U)
    assert mm == pytest.approx(0.005) and deg == pytest.approx(2.0)


@pytest.mark.slow
def test_camera_calibration_updates_the_cell_file_within_the_targets(tmp_path: Path) -> None:
    cell = tmp_path / "cell.json"
    table = subprocess.run([*VTAC, "table", "-o", str(cell), "--json"], capture_output=True, text=True)
    assert table.returncode == 0, table.stderr
    run = subprocess.run([*VTAC, "camera", "-o", str(cell), "--places", "4", "--json"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    # The camera is mounted 10 mm and 1 degree off nominal; the calibration must find it within 2 mm and 0.5 deg.
    assert summary["nominal_error_mm"] == pytest.approx(10.0) and summary["nominal_error_deg"] == pytest.approx(1.0)
    assert summary["error_mm"] < 2.0 and summary["error_deg"] < 0.5 and summary["residual_rms_mm"] < 1.0
    calibration = CellCalibration.load(cell)
    assert calibration.table is not None and calibration.camera is not None  # the table part was kept
    assert calibration.camera.places == 4


def test_camera_calibration_refuses_a_file_that_is_not_a_cell_calibration(tmp_path: Path) -> None:
    other = tmp_path / "skin.json"
    other.write_text(json.dumps({"format": "vtac-skin-calibration", "version": 1}))
    run = subprocess.run([*VTAC, "camera", "-o", str(other)], capture_output=True, text=True)
    assert run.returncode == 2 and "not a cell calibration" in run.stderr and "--force" in run.stderr
    assert json.loads(other.read_text())["format"] == "vtac-skin-calibration"
    few = subprocess.run([*VTAC, "camera", "-o", str(tmp_path / "c.json"), "--places", "2"], capture_output=True, text=True)
    assert few.returncode == 2 and "--places" in few.stderr and not (tmp_path / "c.json").exists()


def test_a_calibrated_camera_pose_plans_where_the_object_is() -> None:
    """Planned through the nominal pose of a camera mounted 20 mm / 2 degrees off, the box is off by
    centimetres; through the measured pose, by the camera's few millimetres."""
    from calibration.camera import CameraCalibration
    from calibration.sampling import SkinForceReader
    from drivers.camera.segmentation import segment_object
    from drivers.sim.catalog import builtin_object
    from drivers.sim.objects import sphere_fixture
    from drivers.sim.world import World
    from exploration.config import SessionConfig
    from exploration.contacts import nominal_positions_ee
    from exploration.setup import resolve_box
    from vtac.app.cell import simulated_devices

    world = World(table_height=0.0, raster_resolution=0.0002)
    places = [(0.47, -0.07), (0.63, -0.07), (0.63, 0.07), (0.47, 0.07)]

    def place(k: int) -> None:
        for placed in list(world.objects):
            world.remove(placed.name)
        world.add(sphere_fixture(0.04), places[k], 0.0, name="ball")

    with simulated_devices(world=world, seed=2, arm="inprocess", camera_error=(0.02, 2.0)) as devices:
        procedure = CameraCalibration(
            devices.arm, SkinForceReader(devices.skin), nominal_positions_ee(),
            lambda: segment_object(devices.camera.capture().points)[0], devices.T_base_camera,
            settle=devices.arm.settle,  # type: ignore[attr-defined]
        )
        measured = procedure.run(place, len(places)).T_base_camera
        for placed in list(world.objects):
            world.remove(placed.name)
        tape = world.add(builtin_object("small_tape"), (0.55, 0.01), 0.2)
        low, high = tape.world_bounds()
        config = SessionConfig().replace(table__height=0.0)
        nominal_box, _ = resolve_box(config, devices)
        calibrated_box, source = resolve_box(config, devices, measured)
    assert source == "camera"

    def offset(box) -> float:  # type: ignore[no-untyped-def]
        centre = (np.asarray(box.xy_min) + np.asarray(box.xy_max)) / 2
        return float(np.linalg.norm(centre - (low[:2] + high[:2]) / 2))

    assert offset(nominal_box) > 0.01 and offset(calibrated_box) < 0.003
