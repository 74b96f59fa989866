"""Simulated calibration benches: a miscalibrated skin on the simulated arm, references in a simulated world.

The skin built here deviates from its nominal geometry the way a hand-assembled skin does: every module is
displaced in its plane (uniformly within ``max_offset_m``, 2 mm by default) and slightly in height, and the
skin is mounted on the flange with a small translation and tilt. Only the simulation knows the truth
(:attr:`SimulatedSkinTruth`); the procedures see the arm's measured poses and the skin's frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calibration.geometry import PlateReference, SphereReference
from drivers.skin.base import DEFAULT_T_EE_SKIN, N_MODULES, nominal_module_positions

SPHERE_RADIUS_M = 0.020
SPHERE_XY = (0.45, -0.15)
PLATE_XY = (0.45, 0.15)
PLATE_THICKNESS_M = 0.010


@dataclass(frozen=True, eq=False)
class SimulatedSkinTruth:
    """The true geometry of a simulated skin."""

    module_positions_skin: np.ndarray  # (36, 3) in the true skin frame
    T_ee_skin: np.ndarray  # (4, 4) true mounting

    def module_positions_ee(self) -> np.ndarray:
        T = self.T_ee_skin
        return self.module_positions_skin @ T[:3, :3].T + T[:3, 3]


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K


def perturbed_skin(
    seed: int = 0,
    max_offset_m: float = 2e-3,
    max_height_m: float = 0.2e-3,
    mounting_translation_m: float = 1e-3,
    mounting_tilt_rad: float = math.radians(0.5),
) -> SimulatedSkinTruth:
    """A skin whose modules and mounting deviate from nominal (seeded; same seed, same skin)."""
    rng = np.random.default_rng(seed)
    radius = max_offset_m * np.sqrt(rng.uniform(0.0, 1.0, N_MODULES))
    angle = rng.uniform(0.0, 2.0 * math.pi, N_MODULES)
    positions = nominal_module_positions()
    positions[:, 0] += radius * np.cos(angle)
    positions[:, 1] += radius * np.sin(angle)
    positions[:, 2] += rng.uniform(-max_height_m, max_height_m, N_MODULES)
    T = DEFAULT_T_EE_SKIN.copy()
    direction = rng.normal(size=3)
    T[:3, 3] += mounting_translation_m * direction / np.linalg.norm(direction)
    tilt_axis = np.array([*rng.normal(size=2), 0.0])
    T[:3, :3] = _rotation(tilt_axis, mounting_tilt_rad) @ _rotation(
        np.array([0.0, 0.0, 1.0]), rng.uniform(-1, 1) * mounting_tilt_rad
    )
    return SimulatedSkinTruth(positions, T)


def calibration_world(table_height: float = 0.0):  # -> tuple[World, SphereReference, PlateReference]
    """A table with the two references: a 20 mm sphere and a 120 x 120 x 10 mm plate, at known positions."""
    from drivers.sim.objects import plate_fixture, sphere_fixture
    from drivers.sim.world import World

    world = World(table_height=table_height, raster_resolution=0.0002)
    world.add(sphere_fixture(SPHERE_RADIUS_M), SPHERE_XY, name="reference-sphere")
    world.add(plate_fixture(thickness=PLATE_THICKNESS_M), PLATE_XY, name="reference-plate")
    sphere = SphereReference((SPHERE_XY[0], SPHERE_XY[1], table_height + 2 * SPHERE_RADIUS_M), SPHERE_RADIUS_M)
    plate = PlateReference(table_height + PLATE_THICKNESS_M, PLATE_XY)
    return world, sphere, plate
