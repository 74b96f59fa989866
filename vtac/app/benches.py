"""Simulated calibration benches: a miscalibrated skin on the simulated arm, references in a simulated world.

The skin built here deviates from its nominal geometry the way a hand-assembled skin does: every module is
displaced in its plane (uniformly within ``max_offset_m``, 2 mm by default) and slightly in height, and the
skin is mounted on the flange with a small translation and tilt. Only the simulation knows the truth
(:attr:`SimulatedSkinTruth`); the procedures see the arm's measured poses and the skin's frames.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import numpy as np

from calibration.geometry import PlateReference, SphereReference, calibrate_geometry
from calibration.rig import SimulatedIndenterRig, indentation_plan, record_force_calibration
from drivers.sim.imperfections import Imperfections
from drivers.sim.objects import ObjectModel, plate_fixture
from drivers.sim.objects import sphere as sphere_mesh
from drivers.sim.skin_driver import open_simulated_skin
from drivers.sim.world import World

SPHERE_RADIUS_M = 0.020
SPHERE_XY = (0.45, -0.07)
PLATE_XY = (0.45, 0.07)
PLATE_THICKNESS_M = 0.010


@dataclass(frozen=True, eq=False)
class SimulatedSkinTruth:
    """The true geometry of a simulated skin."""

    module_positions_skin: np.ndarray  # (36, 3) in the true skin frame
    T_ee_skin: np.ndarray  # (4, 4) true mounting

    def module_positions_ee(self) -> np.ndarray:
        T = self.T_ee_skin
        return self.module_positions_skin @ T[:3, :3].T + T[:3, 3]


def perturbed_skin(
    seed: int = 0,
    max_offset_m: float = 2e-3,
    max_height_m: float = 0.2e-3,
    mounting_translation_m: float = 1e-3,
    mounting_tilt_rad: float = math.radians(0.5),
) -> SimulatedSkinTruth:
    """A skin whose modules and mounting deviate from nominal (seeded; same seed, same skin): the draw of
    :class:`drivers.sim.imperfections.Imperfections` with these amounts."""
    amounts = Imperfections(
        module_offset_mm=max_offset_m * 1e3, module_height_mm=max_height_m * 1e3,
        mounting_mm=mounting_translation_m * 1e3, mounting_deg=math.degrees(mounting_tilt_rad),
    )
    return SimulatedSkinTruth(amounts.true_module_positions(seed), amounts.true_T_ee_skin(seed))


def calibration_world(table_height: float = 0.0):  # -> tuple[World, SphereReference, PlateReference]
    """A table with the two references: a 20 mm sphere and a 120 x 120 x 10 mm plate, at known positions."""
    world = World(table_height=table_height, raster_resolution=0.0002)
    # A finely tessellated ball (facet sag ~1 um): the mirror balance is only as symmetric as the mesh.
    ball = ObjectModel("sphere", [sphere_mesh(SPHERE_RADIUS_M, (0.0, 0.0, SPHERE_RADIUS_M), resolution=160)], "ball", "fixture")
    world.add(ball, SPHERE_XY, name="reference-sphere")
    world.add(plate_fixture(thickness=PLATE_THICKNESS_M), PLATE_XY, name="reference-plate")
    sphere = SphereReference((SPHERE_XY[0], SPHERE_XY[1], table_height + 2 * SPHERE_RADIUS_M), SPHERE_RADIUS_M)
    plate = PlateReference(table_height + PLATE_THICKNESS_M, PLATE_XY)
    return world, sphere, plate


@contextlib.contextmanager
def simulated_skin(
    seed: int = 0, force_source=None, clock_scale: float = 5.0, dead_modules: tuple[int, ...] = (), noise_counts: float = 2.0
):  # -> Iterator[StreamingSkin]
    """The simulated skin of ``seed`` (its optics and serial number follow from the seed) on a pty, read by the
    real serial driver (connected); ``force_source``: ``() -> (36, 3)`` module forces, N."""
    with open_simulated_skin(
        force_source, seed=seed, clock_scale=clock_scale, dead_modules=tuple(dead_modules), noise_counts=noise_counts
    ) as (skin, _device):
        yield skin


def record_force_on_simulated_rig(
    seed: int = 0,
    trials_per_module: int = 8,
    steps_per_trial: int = 10,
    dead_modules: tuple[int, ...] = (),
    clock_scale: float = 5.0,
    plan_seed: int = 1,
):  # -> ForceRecording
    """Run the indenter procedure on the simulated skin of ``seed`` through the real skin driver."""
    rig = SimulatedIndenterRig(seed=plan_seed)
    plan = indentation_plan(trials_per_module=trials_per_module, steps_per_trial=steps_per_trial, seed=plan_seed)
    with simulated_skin(seed, rig, clock_scale, dead_modules) as skin:
        return record_force_calibration(skin, rig, plan)


@dataclass(frozen=True, eq=False)
class SimulatedGeometryRun:
    """A geometric calibration on the simulated bench, with the truth it can be judged against."""

    result: object  # calibration.geometry.GeometryResult
    truth: SimulatedSkinTruth
    error_before_rms_m: float
    error_after_rms_m: float
    error_after_max_m: float
    sim_time_s: float


def calibrate_geometry_on_simulated_bench(
    base,  # SkinCalibration with force models, for the simulated skin of ``skin_seed``
    truth: SimulatedSkinTruth,
    skin_seed: int = 0,
    config=None,  # GeometryConfig
    modules: list[int] | None = None,
    clock_scale: float = 5.0,
    frames_per_reading: int = 8,
) -> SimulatedGeometryRun:
    """Run :class:`~calibration.geometry.GeometryProcedure` with the simulated arm carrying the skin ``truth``.

    The module forces the procedure reads come from the simulated skin (driven by the arm's pad forces)
    through the real serial driver, converted by ``base``'s force models.
    """
    from drivers.sim.arm import SimArm  # loads scipy.signal: the geometry bench only, not the force rig

    world, sphere, plate = calibration_world()
    arm = SimArm(
        world, true_module_positions=truth.module_positions_skin, T_ee_skin=truth.T_ee_skin, start_position=(0.45, 0.0, 0.15)
    )
    with arm, simulated_skin(skin_seed, arm.module_forces, clock_scale) as skin:
        result = calibrate_geometry(arm, skin, base, sphere, plate, config, modules, frames_per_reading)
    true_ee = truth.module_positions_ee()
    before = np.linalg.norm(base.module_positions_ee - true_ee, axis=1)
    after = np.linalg.norm(result.module_positions_ee - true_ee, axis=1)
    return SimulatedGeometryRun(
        result=result,
        truth=truth,
        error_before_rms_m=float(np.sqrt(np.mean(before**2))),
        error_after_rms_m=float(np.sqrt(np.mean(after**2))),
        error_after_max_m=float(after.max()),
        sim_time_s=arm.time_s,
    )
