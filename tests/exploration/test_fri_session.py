"""A session through the KUKA FRI driver, against the simulated KRC on loopback UDP."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.arm.config import ArmConfig, make_arm
from drivers.arm.fri.krc_sim import KrcSim
from drivers.sim.arm import SimArm
from drivers.sim.objects import builtin_object
from drivers.sim.world import World
from drivers.skin.config import SkinConfig, make_skin
from exploration.config import SessionConfig
from exploration.devices import Devices
from exploration.session import replay_session, run_session
from tests.exploration.conftest import POSES, top_surface_errors


@pytest.mark.slow
def test_session_through_the_fri_driver(tmp_path: Path) -> None:
    world = World()
    placed = world.add(builtin_object("hairpin"), POSES["hairpin"][:2], POSES["hairpin"][2])
    sim = SimArm(world)
    sim.connect()
    fri = make_arm(ArmConfig(type="fri", fri_host="127.0.0.1", fri_port=0, connect_timeout=10.0, link_timeout=5.0))
    krc = KrcSim(sim, ("127.0.0.1", fri.bind()))  # type: ignore[attr-defined]
    krc.start()
    try:
        fri.connect()
        skin = make_skin(
            SkinConfig(type="sim", content="counts+forces", rate_hz=150, timeout=2.0), force_source=sim.module_forces
        )
        with skin:
            low, high = placed.world_bounds()
            devices = Devices(
                arm=fri,
                skin=skin,
                description={"arm": {"type": "fri"}, "skin": {"type": "sim"}},
                sim_time=lambda: sim.time_s,
            )
            # The FRI arm evaluates the skin stop conditions on the skin driver's frames, as with a real robot.
            config = SessionConfig(seed=1).replace(
                grid__step=0.03, table__height=0.0, grid__bbox_min=(low[0], low[1]), grid__bbox_max=(high[0], high[1]),
                grid__top_z=high[2],
            )
            result = run_session(config, devices, tmp_path)
    finally:
        fri.close()
        krc.stop()
    assert krc.error is None
    assert result.abort is None and result.completed == result.vertices and result.points > 10
    distance, _, coverage = top_surface_errors("hairpin", result.cloud_points)
    assert np.all(np.abs(distance) < 0.004) and np.mean(coverage < 0.008) > 0.8
    replayed = replay_session(tmp_path, tmp_path / "replay.pcd")
    assert replayed.identical is True
