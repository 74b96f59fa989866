"""Sessions find the table as a real cell does: the cell calibration's plane, a configured height, or RANSAC."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calibration.cell import CellCalibration
from calibration.errors import SerialMismatchError
from exploration.replaying import replay_session
from exploration.sessiondir import read_recorded_session
from tests.exploration.conftest import run_simulated, session_config

SEED = 5  # session_config's seed (the noise); the cell's skin is the simulated skin 0 whatever the seed


@pytest.fixture(scope="module")
def cell_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from calibration.table import calibrate_table
    from drivers.sim.world import World
    from vtac.app.cell import simulated_devices

    with simulated_devices(world=World(table_height=0.0), seed=SEED) as devices:
        result = calibrate_table(devices.arm, devices.skin, None, [(0.45, -0.14), (0.65, -0.14), (0.55, 0.14)])
        serial = devices.skin.identify().serial_number
    return CellCalibration(devices.cell, serial).with_table(result.plane).save(tmp_path_factory.mktemp("cell") / "cell.json")


def _tape_config(**changes: object):  # -> SessionConfig
    # A light beta and a grid reaching past the tape: presses beside it end on the table with contacts.
    config = session_config("small_tape", grid__step=0.03, grid__margin=0.02, press__beta=0.12)
    return config.replace(table__height=None, **changes)


@pytest.mark.slow
def test_a_session_filters_the_table_with_the_calibrated_plane_and_replay_keeps_it(cell_file: Path, tmp_path: Path) -> None:
    result = run_simulated(_tape_config(cell_calibration=str(cell_file)), tmp_path / "session")
    assert result.abort is None and result.table_method == "calibration" and "table_note" not in result.summary()
    assert result.table_points > 20 and np.all(result.cloud_points[:, 2] > 0.005)  # only the 12 mm tape is left
    plane = CellCalibration.load(cell_file).table
    assert plane is not None
    recorded = read_recorded_session(tmp_path / "session").config
    np.testing.assert_array_equal(recorded.table.plane, (*plane.normal, plane.offset))
    replayed = replay_session(tmp_path / "session", tmp_path / "replay.pcd")
    assert replayed.identical and replayed.table_method == "calibration"
    np.testing.assert_array_equal(replayed.cloud_points, result.cloud_points)


@pytest.mark.slow
def test_without_a_known_table_a_session_falls_back_to_ransac_and_says_so(tmp_path: Path) -> None:
    result = run_simulated(_tape_config(), tmp_path)
    summary = result.summary()
    assert result.table_method == "ransac" and "RANSAC" in summary["table_note"]
    assert result.table_points > 20 and np.all(result.cloud_points[:, 2] > 0.005)
    assert read_recorded_session(tmp_path).config.table.plane is None


def test_a_cell_calibration_of_another_skin_is_refused_before_any_motion(cell_file: Path, tmp_path: Path) -> None:
    serial = json.loads(cell_file.read_text())["skin_serial"]
    config = _tape_config(cell_calibration=str(cell_file))
    with pytest.raises(SerialMismatchError, match=f"{serial}.*SK-5C000006"):
        run_simulated(config.replace(sim__skin_seed=6), tmp_path / "other")  # another simulated skin mounted
    assert not (tmp_path / "other" / "session.mcap").exists()


def test_explore_cli_names_both_serials_in_one_line(cell_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "s"
    toml = tmp_path / "session.toml"
    toml.write_text("[sim]\nskin_seed = 9\n")  # the cell carries another simulated skin than the calibrated one
    run = subprocess.run(
        [sys.executable, "-m", "vtac", "explore", "--object", "small_tape", "--seed", "3", "--config", str(toml),
         "--cell-calibration", str(cell_file), "-o", str(out)],
        capture_output=True, text=True,
    )
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1 and "Traceback" not in run.stderr
    assert "SK-5C000000" in run.stderr and "SK-5C000009" in run.stderr and not (out / "session.mcap").exists()


def test_without_a_box_the_cells_camera_plans_the_grid_and_the_world_is_not_read(tmp_path: Path) -> None:
    """The plan covers the object the camera saw (its true footprint within the camera margin), and only the
    simulator itself asks the world for its objects' bounds (its height raster), never the session."""
    import inspect

    from drivers.sim.catalog import builtin_object
    from drivers.sim.world import PlacedObject, World

    world = World(table_height=0.0)
    placed = world.add(builtin_object("small_tape"), (0.56, 0.02), 0.4)
    asked: list[str] = []
    original = PlacedObject.world_bounds

    def spy(self: PlacedObject):  # type: ignore[no-untyped-def]
        caller = inspect.stack()[1].frame.f_globals.get("__name__", "")
        if not caller.startswith("drivers.sim."):
            asked.append(caller)
        return original(self)

    low, high = original(placed)
    PlacedObject.world_bounds = spy  # type: ignore[method-assign]
    try:
        config = session_config("small_tape", grid__step=0.03)
        result = run_simulated(config, tmp_path, world=world)
    finally:
        PlacedObject.world_bounds = original  # type: ignore[method-assign]
    assert not asked and result.plan_source == "camera" and result.summary()["plan"] == "camera"
    plan = read_recorded_session(tmp_path).plan
    vertices = np.asarray(plan.vertices)
    # The grid spans the camera's box: the tape's footprint, give or take the camera's few millimetres.
    assert np.all(vertices.min(axis=0) <= low[:2] + 0.004) and np.all(vertices.max(axis=0) >= high[:2] - 0.004)
    assert np.all(vertices.min(axis=0) >= low[:2] - 0.012) and np.all(vertices.max(axis=0) <= high[:2] + 0.012)
    assert len(result.cloud_points) > 0 and np.all(result.cloud_points[:, 2] > 0.005)
