from __future__ import annotations

import numpy as np
import pytest

from drivers.arm.base import TOOL_DOWN, pose
from drivers.errors import ConfigError
from drivers.sim.objects import plate_fixture, sphere_fixture
from drivers.sim.pads import (
    PadArray,
    PadParams,
    footprint_offsets,
    inverse_static_force,
    normal_force,
    shear_step,
    wrench_matrix,
)
from drivers.sim.world import World
from drivers.skin.base import DEFAULT_T_EE_SKIN, nominal_module_positions


def skin_pose(x: float, y: float, z: float) -> np.ndarray:
    """Skin frame facing down with its sensing surface at height z."""
    return pose((x, y, z + 0.0), TOOL_DOWN) @ np.eye(4)


def test_normal_force_law() -> None:
    p = PadParams(damping=0.0)
    d = np.array([-1e-3, 0.0, 5e-4, 1e-3])
    f = normal_force(d, 0.0, p)
    assert f[0] == 0 and f[1] == 0
    assert f[3] / f[2] == pytest.approx(2**1.5)  # Hertz below bottom-out
    assert f[3] == pytest.approx(p.hertz_stiffness * 1e-3**1.5)
    deep = np.array([p.bottom_out_fraction * p.thickness, p.bottom_out_fraction * p.thickness + 1e-4])
    stiffening = np.diff(normal_force(deep, 0.0, p))[0] / 1e-4
    assert stiffening > p.backing_stiffness  # the backing adds stiffness beyond bottom-out
    assert normal_force(np.array(1.0), 0.0, p) == p.max_force
    assert inverse_static_force(3.0, p) == pytest.approx((3.0 / p.hertz_stiffness) ** (2 / 3))


def test_hunt_crossley_damping_resists_compression_only_while_moving() -> None:
    p = PadParams(damping=30.0)
    loading, resting, unloading = normal_force(np.full(3, 1e-3), np.array([0.01, 0.0, -0.01]), p)
    assert loading > resting > unloading > 0


def test_shear_sticks_then_slides() -> None:
    p = PadParams(shear_stiffness=1000.0, friction_coefficient=0.5)
    anchor = np.full((1, 2), np.nan)
    fn = np.array([2.0])
    shear, anchor = shear_step(anchor, np.array([[0.0, 0.0]]), fn, p)
    assert shear == pytest.approx(np.zeros((1, 2)))
    shear, anchor = shear_step(anchor, np.array([[0.0005, 0.0]]), fn, p)  # 0.5 N < mu F = 1 N: sticks
    assert shear[0] == pytest.approx([-0.5, 0.0])
    shear, anchor = shear_step(anchor, np.array([[0.003, 0.0]]), fn, p)  # would be 3 N: slides at 1 N
    assert shear[0] == pytest.approx([-1.0, 0.0])
    shear, _ = shear_step(anchor, np.array([[0.003, 0.0]]), np.array([0.0]), p)
    assert shear[0] == pytest.approx([0.0, 0.0])


def test_footprints_and_params() -> None:
    assert footprint_offsets(PadParams(footprint_samples=1)).shape == (1, 2)
    assert footprint_offsets(PadParams(footprint_samples=9)).shape == (9, 2)
    with pytest.raises(ConfigError):
        PadParams(footprint_samples=4)


def test_flat_contact_is_uniform_and_pushes_into_the_skin() -> None:
    world = World()
    pads = PadArray(world, nominal_module_positions(), PadParams(damping=0.0))
    T = skin_pose(0.55, 0.0, -0.001)  # 1 mm into the table
    state = pads.state(T)
    expected = PadParams().hertz_stiffness * 1e-3**1.5
    assert state.forces_base[:, 2] == pytest.approx(np.full(36, expected))
    assert state.forces_skin[:, 2] == pytest.approx(np.full(36, -expected))  # along skin -z, as the skin contract says
    assert state.compression == pytest.approx(np.full(36, 1e-3))
    assert state.wrench_skin_origin[:3] == pytest.approx([0, 0, 36 * expected])
    assert state.wrench_skin_origin[3:] == pytest.approx([0, 0, 0], abs=1e-12)
    free = pads.state(skin_pose(0.55, 0.0, 0.002))
    assert not free.forces_base.any()


def test_plate_edge_touches_only_modules_over_the_plate() -> None:
    world = World()
    world.add(plate_fixture(0.1, 0.1, 0.01), (0.55, 0.0))
    pads = PadArray(world, nominal_module_positions(), PadParams(damping=0.0, shear=False))
    # Skin centred on the plate's +x edge, 1 mm below its top: the columns with x < 0 (over the plate) touch.
    T = skin_pose(0.60, 0.0, 0.009)
    positions = nominal_module_positions() @ T[:3, :3].T + T[:3, 3]
    forces = pads.state(T).forces_base
    over = positions[:, 0] < 0.598
    off = positions[:, 0] > 0.602
    assert np.all(forces[over, 2] > 3.0) and np.all(forces[off, 2] == 0.0)


def test_wrench_matrix_gives_moments() -> None:
    arms = np.array([[0.01, 0.0, 0.0], [-0.01, 0.0, 0.0]])
    forces = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0]])
    w = wrench_matrix(arms) @ forces.ravel()
    assert w == pytest.approx([0, 0, 3.0, 0, -0.01, 0])  # r x F: x-offset and +z force -> -y moment


def test_sphere_pushes_along_its_normal() -> None:
    world = World()
    world.add(sphere_fixture(0.02), (0.55, 0.0))
    pads = PadArray(world, nominal_module_positions(), PadParams(damping=0.0, shear=False, footprint_samples=1))
    T = skin_pose(0.55 - 0.0125, 0.0, 0.0395)  # module column 0 near the sphere's top, offset in -x
    forces = pads.state(T).forces_base
    touching = np.linalg.norm(forces, axis=1) > 0
    assert touching.any()
    positions = nominal_module_positions() @ T[:3, :3].T + T[:3, 3]
    lateral = positions[touching, 0] - 0.55
    # Off-centre modules are pushed away from the sphere's axis.
    assert np.all(np.sign(forces[touching, 0]) == np.sign(lateral)) or np.all(np.abs(lateral) < 1e-9)
    assert DEFAULT_T_EE_SKIN[2, 3] == pytest.approx(0.035)


def test_clear_of_world_is_exactly_where_no_pad_touches() -> None:
    world = World()
    world.add(plate_fixture(), (0.55, 0.0), 0.0)  # top at 10 mm
    pads = PadArray(world, nominal_module_positions())
    heights = np.linspace(0.005, 0.015, 101)  # the skin's sensing surface from 5 mm into the plate to 5 mm above it
    T = skin_pose(0.55, 0.0, 0.0)
    clear = pads.clear_of_world(heights, T)
    assert clear.any() and not clear.all()
    for z, free in zip(heights, clear, strict=True):
        T[2, 3] = z
        forces, _ = pads.evaluate(T)
        if free:
            assert not forces.any()
    assert not clear[heights < 0.010].any()  # below the plate's top: never clear (the surface must be looked at)
    T[2, 3] = 0.009
    pads.evaluate(T)  # pressed: the pads hold shear anchors until a lookup sees them released
    assert not pads.clear_of_world(np.array([0.5]), T).any()
