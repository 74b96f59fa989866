"""Simulated sessions shared by the exploration tests (each one runs once per test session)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from exploration.config import SessionConfig
from exploration.session import run_session
from exploration.sessiondir import SessionResult
from vtac.app.cell import simulated_devices

# Small objects and a coarse grid keep every session to a few seconds.
POSES = {"hairpin": (0.55, 0.02, 0.3), "allen_key": (0.52, -0.03, 1.2), "small_tape": (0.6, 0.05, 0.0)}


def session_config(name: str, seed: int = 5, **changes: object) -> SessionConfig:
    # The table height is configured, as on a rig whose table is known (the simulated table is at z = 0).
    config = SessionConfig(seed=seed).replace(
        object__name=name, object__pose=POSES[name], grid__step=0.02, table__height=0.0
    )
    return config.replace(**changes) if changes else config


def run_simulated(
    config: SessionConfig, output: Path, skin_device: dict | None = None, world: object = None, **kwargs: object
) -> SessionResult:
    assert config.object.name is not None
    with simulated_devices(
        config.object.name, config.object.pose, seed=config.seed, skin_device=skin_device or {}, world=world,
        skin_seed=config.sim.skin_seed,
    ) as devices:
        return run_session(config, devices, output, **kwargs)  # type: ignore[arg-type]


@pytest.fixture(scope="session")
def explored(tmp_path_factory: pytest.TempPathFactory) -> dict[str, SessionResult]:
    """One uninterrupted session per object."""
    results = {}
    for name in POSES:
        results[name] = run_simulated(session_config(name), tmp_path_factory.mktemp(name))
    return results


def top_surface_errors(name: str, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(signed distance of each point to the object, over-the-object mask, distance of the object's top to the cloud)."""
    from scipy.spatial import cKDTree

    from drivers.sim.catalog import builtin_object
    from drivers.sim.world import World

    world = World()
    placed = world.add(builtin_object(name), POSES[name][:2], POSES[name][2])
    height = world.height_at(points[:, :2])
    on_object = height > world.table_height + 0.0005
    low, high = placed.world_bounds()
    xs, ys = np.meshgrid(np.arange(low[0], high[0], 0.001), np.arange(low[1], high[1], 0.001))
    grid = np.column_stack([xs.ravel(), ys.ravel()])
    top = grid[world.height_at(grid) > world.table_height + 0.0005]
    coverage, _ = cKDTree(points[:, :2]).query(top)
    return world.signed_distance(points), on_object, coverage
