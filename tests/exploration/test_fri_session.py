"""A session through the KUKA FRI driver, against the simulated KRC on loopback UDP."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.arm.fri.client import FriArm
from drivers.sim.catalog import builtin_object
from drivers.sim.world import World
from exploration.config import SessionConfig
from exploration.replaying import replay_session
from exploration.session import run_session
from tests.exploration.conftest import POSES, top_surface_errors
from vtac.app.cell import simulated_cell


@pytest.mark.slow
def test_session_through_the_fri_driver(tmp_path: Path) -> None:
    world = World()
    placed = world.add(builtin_object("hairpin"), POSES["hairpin"][:2], POSES["hairpin"][2])
    # The simulated cell runs its arm behind the simulated KRC on loopback UDP and hands over an FRI address: the
    # session drives the arm through the FRI driver and evaluates the skin stop conditions on the skin driver's
    # frames, as with a real robot.
    devices, cell = simulated_cell(world=world, seed=1, arm="fri")
    assert cell.arm is None and cell.arm_config is not None and cell.arm_config.type == "fri"
    with devices:
        assert isinstance(devices.arm, FriArm)
        low, high = placed.world_bounds()
        config = SessionConfig(seed=1).replace(
            grid__step=0.03, table__height=0.0, grid__bbox_min=(low[0], low[1]), grid__bbox_max=(high[0], high[1]),
            grid__top_z=high[2],
        )
        result = run_session(config, devices, tmp_path)
        krc = cell.krc
    assert krc.error is None
    assert result.abort is None and result.completed == result.vertices and result.points > 10
    distance, _, coverage = top_surface_errors("hairpin", result.cloud_points)
    assert np.all(np.abs(distance) < 0.004) and np.mean(coverage < 0.008) > 0.8
    replayed = replay_session(tmp_path, tmp_path / "replay.pcd")
    assert replayed.identical is True
