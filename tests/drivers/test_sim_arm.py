from __future__ import annotations

import threading

import numpy as np
import pytest

from drivers.arm.base import Arm, ImpedanceParams, SafetyLimits, StopCondition, pose
from drivers.arm.config import ArmConfig, make_arm
from drivers.errors import ArmFault, ConfigError, DeviceNotConnected, MotionAborted, SafetyLimitExceeded
from drivers.sim.arm import SimArm
from drivers.sim.objects import plate_fixture
from drivers.sim.pads import PadParams, inverse_static_force
from drivers.sim.world import World
from drivers.skin.base import DEFAULT_T_EE_SKIN, nominal_module_positions

SKIN_OFFSET = float(DEFAULT_T_EE_SKIN[2, 3])  # the skin's sensing surface is this far below the flange


def connected_arm(world: World | None = None, **kwargs) -> SimArm:
    arm = SimArm(world or World(), **kwargs)
    arm.connect()
    return arm


def test_protocol_and_factory() -> None:
    world = World()
    arm = SimArm(world, seed=3, start_position=(0.5, 0.1, 0.2))
    assert isinstance(arm, Arm)
    assert arm.world is world
    assert arm.state().T_base_ee[:3, 3] == pytest.approx([0.5, 0.1, 0.2])
    with pytest.raises(ConfigError):
        make_arm(ArmConfig(type="ur5"))
    with pytest.raises(ConfigError, match="known: fri"):  # the simulated arm is a simulated cell's, not a backend
        make_arm(ArmConfig(type="sim"))
    with pytest.raises(DeviceNotConnected):
        arm.move_to(pose((0.5, 0.1, 0.1)), 0.05)


@pytest.mark.parametrize("penetration", [0.01, 0.03])
def test_press_on_rigid_table_settles_at_stiffness_times_commanded_penetration(penetration: float) -> None:
    arm = connected_arm()
    k_z = ImpedanceParams().stiffness[2]
    contact_z = SKIN_OFFSET  # flange height at which the pads touch the table (z = 0)
    arm.move_to(pose((0.55, 0.0, contact_z + 0.005)), 0.05)
    result = arm.press(StopCondition(depth=0.005 + penetration, timeout=10.0), speed=0.01)
    assert result.reason == "depth"  # the setpoint ran its travel; the arm rests on the table short of it
    state = arm.settle(1.5)
    commanded = contact_z - state.T_base_ee_commanded[2, 3]
    assert commanded == pytest.approx(penetration, abs=1e-6)
    force = state.wrench[2]
    assert force == pytest.approx(k_z * commanded, rel=0.05)  # the criterion
    # The residual is the pads' own compliance in series: exact once their compression is accounted.
    pad_compression = inverse_static_force(force / 36, PadParams())
    assert force == pytest.approx(k_z * (commanded - pad_compression), rel=0.005)
    assert np.sum(arm.module_forces(), axis=0) == pytest.approx([0.0, 0.0, -force], abs=1e-6)


def test_compliance_keeps_force_under_limit_on_a_taller_object() -> None:
    world = World()
    world.add(plate_fixture(0.15, 0.15, 0.03), (0.55, 0.0))  # 3 cm taller than the table the press expects
    arm = connected_arm(world)
    arm.move_to(pose((0.55, 0.0, 0.08)), 0.05)
    # A press planned for a table 5 cm below the pads: the object meets it 3 cm early.
    result = arm.press(StopCondition(depth=0.05, timeout=20.0), speed=0.02)
    limit = arm.limits.max_force
    k_z = ImpedanceParams().stiffness[2]
    assert result.reason == "depth"
    assert result.max_force < limit
    assert result.state.wrench[2] == pytest.approx(k_z * 0.035, rel=0.08)  # 5 cm - 1.5 cm of free travel
    assert arm.state().T_base_ee[2, 3] == pytest.approx(0.03 + SKIN_OFFSET, abs=1e-3)


def test_force_limit_ends_a_press_and_backs_off() -> None:
    limits = SafetyLimits(max_force=10.0)
    arm = connected_arm(limits=limits, impedance=ImpedanceParams(stiffness=(2000, 2000, 2000, 200, 200, 200)))
    arm.move_to(pose((0.55, 0.0, SKIN_OFFSET + 0.004)), 0.05)
    result = arm.press(StopCondition(depth=0.03, timeout=10.0), speed=0.01)
    assert result.reason == "force_limit"
    assert result.max_force > 10.0
    after = arm.state()
    assert np.linalg.norm(after.wrench[:3]) < 1e-9  # backed off the table
    assert after.T_base_ee[2, 3] > SKIN_OFFSET + 0.003


def test_stop_conditions_on_force_and_skin() -> None:
    arm = connected_arm()
    arm.move_to(pose((0.55, 0.0, SKIN_OFFSET + 0.003)), 0.05)
    start = arm.state()
    result = arm.press(StopCondition(force_above=4.0, depth=0.03), speed=0.005)
    assert result.reason == "force"
    assert 4.0 < result.max_force < 5.0
    assert result.trace["force"].shape == result.trace["depth"].shape and len(result.trace["time_s"]) > 100
    arm.teleport(start.T_base_ee)
    result = arm.press(StopCondition(module_force_above=0.2, depth=0.03), speed=0.005)
    assert result.reason == "module_force"
    assert np.linalg.norm(arm.module_forces(), axis=1).max() > 0.2
    arm.teleport(start.T_base_ee)
    result = arm.press(StopCondition(skin_force_above=3.0, depth=0.03), speed=0.005)
    assert result.reason == "skin_force"
    assert np.linalg.norm(arm.module_forces().sum(axis=0)) == pytest.approx(3.0, abs=0.2)
    arm.teleport(start.T_base_ee)
    result = arm.press(StopCondition(depth=0.03, timeout=0.2), speed=0.005)
    assert result.reason == "timeout" and result.duration == pytest.approx(0.2, abs=2e-3)


def test_safety_refusals_happen_before_anything_moves() -> None:
    arm = connected_arm()
    before = arm.state()
    with pytest.raises(SafetyLimitExceeded):
        arm.move_to(pose((1.5, 0.0, 0.2)), 0.05)  # outside the workspace box
    with pytest.raises(SafetyLimitExceeded):
        arm.move_to(pose((0.5, 0.0, 0.2)), 1.0)  # above max_speed
    with pytest.raises(SafetyLimitExceeded):
        arm.press(StopCondition(depth=0.5), speed=0.01)  # the press would leave the box through the floor
    with pytest.raises(SafetyLimitExceeded):
        arm.press(StopCondition(force_above=80.0), speed=0.01)  # stop force above the force limit
    with pytest.raises(SafetyLimitExceeded):
        arm.press(StopCondition(), speed=0.3)
    with pytest.raises(ConfigError):
        arm.set_impedance(ImpedanceParams(stiffness=(9000, 2000, 300, 200, 200, 200)))
    after = arm.state()
    assert after.time_s == before.time_s  # no cycle was simulated
    assert after.T_base_ee_commanded == pytest.approx(before.T_base_ee_commanded)


def test_move_to_reaches_a_rotated_target() -> None:
    arm = connected_arm()
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])
    target = pose((0.45, 0.1, 0.2), R)
    state = arm.move_to(target, 0.1)
    assert state.T_base_ee[:3, 3] == pytest.approx(target[:3, 3], abs=3e-4)
    assert state.T_base_ee[:3, :3] == pytest.approx(R, abs=2e-3)


def test_stop_aborts_and_recover_clears() -> None:
    arm = connected_arm(pacing=True)
    arm.move_to(pose((0.55, 0.0, 0.2)), 0.1)
    errors: list[BaseException] = []
    running = threading.Event()

    def skin_measure() -> np.ndarray:  # called every cycle of a paced press: proves the press is under way
        running.set()
        return np.zeros((36, 3))

    def press() -> None:
        try:
            arm.press(StopCondition(module_force_above=50.0, depth=0.1, timeout=30.0), speed=0.01, skin=skin_measure)
        except BaseException as exc:
            errors.append(exc)

    worker = threading.Thread(target=press)
    worker.start()
    assert running.wait(10.0)
    arm.stop()
    worker.join(10.0)
    assert not worker.is_alive() and len(errors) == 1 and isinstance(errors[0], MotionAborted)
    with pytest.raises(ArmFault):
        arm.move_to(pose((0.55, 0.0, 0.2)), 0.1)
    arm.recover()
    arm.pacing = False
    assert arm.move_to(pose((0.55, 0.0, 0.2)), 0.1).fault is None


def test_true_module_positions_and_mounting_drive_the_contact() -> None:
    world = World()
    world.add(plate_fixture(0.05, 0.05, 0.01), (0.55, 0.0))
    positions = nominal_module_positions()
    positions[0] += (0.0, 0.0, 0.001)  # module 0 sits 1 mm proud of the others
    arm = connected_arm(world, true_module_positions=positions)
    arm.teleport(pose((0.55, 0.0, SKIN_OFFSET + 0.01 + 0.0005)))  # pads 0.5 mm above the plate
    arm.step(1)
    forces = np.linalg.norm(arm.module_forces(), axis=1)
    assert forces[0] > 0 and np.count_nonzero(forces) == 1
    assert arm.module_positions_base()[0, 2] == pytest.approx(0.0105 - 0.001, abs=1e-6)
    mounted = np.eye(4)
    mounted[2, 3] = 0.045
    arm2 = connected_arm(world, T_ee_skin=mounted)
    assert arm2.T_base_skin()[2, 3] == pytest.approx(arm2.state().T_base_ee[2, 3] - 0.045)


def test_reference_wrench_is_the_pad_sum_and_noise_is_seeded() -> None:
    arm = connected_arm()
    arm.teleport(pose((0.56, 0.01, SKIN_OFFSET - 0.0008)))
    arm.step(1)
    forces_skin = arm.module_forces()
    w = arm.reference_wrench()
    assert w[:3] == pytest.approx(forces_skin.sum(axis=0))
    moments = np.cross(nominal_module_positions(), forces_skin).sum(axis=0)
    assert w[3:] == pytest.approx(moments, abs=1e-9)
    a = connected_arm(seed=5, wrench_noise_std=(0.1, 0.01))
    b = connected_arm(seed=5, wrench_noise_std=(0.1, 0.01))
    wa, wb = a.state().wrench, b.state().wrench
    assert wa == pytest.approx(wb) and np.abs(wa).max() > 0  # noisy, and the same noise for the same seed
    assert a.reference_wrench(noise_std=(0.2, 0.0)) == pytest.approx(b.reference_wrench(noise_std=(0.2, 0.0)))


def test_deterministic_presses() -> None:
    results = []
    for _ in range(2):
        world = World()
        world.add(plate_fixture(0.04, 0.04, 0.01), (0.56, 0.01))
        arm = connected_arm(world)
        arm.move_to(pose((0.55, 0.0, 0.06)), 0.05)
        results.append(arm.press(StopCondition(force_above=6.0, depth=0.04), speed=0.01))
    assert results[0].depth == results[1].depth and results[0].duration == results[1].duration
    assert results[0].state.wrench == pytest.approx(results[1].state.wrench, abs=0)


def _vertex_cycle(arm: SimArm, x: float) -> list[object]:
    """A vertex of an exploration: travel above it, a guarded descent, a press into the object, back up."""
    arm.set_impedance(ImpedanceParams(stiffness=(2000.0, 2000.0, 1000.0, 200.0, 200.0, 200.0)))
    above = pose((x, 0.0, 0.12))
    travel = arm.move_to(above, 0.1)
    descent = arm.press(StopCondition(force_above=38.0, module_force_above=0.8, depth=0.05, timeout=10.0), 0.05)
    press = arm.press(
        StopCondition(force_above=38.0, module_force_above=4.0, skin_force_above=30.0, depth=0.03, timeout=10.0), 0.02
    )
    back = arm.move_to(above, 0.1)
    return [travel, descent, press, back]


def test_coasting_through_free_space_gives_the_stepped_motion() -> None:
    world = World()
    world.add(plate_fixture(), (0.55, 0.0), 0.0)
    stepped, coasted = connected_arm(world, coasting=False), connected_arm(world)
    for x in (0.54, 0.56):
        expected, got = _vertex_cycle(stepped, x), _vertex_cycle(coasted, x)
        for a, b in zip(expected[::3], got[::3], strict=True):  # the moves
            assert a.time_s == b.time_s  # type: ignore[attr-defined]  # the same cycles, to the bit
            np.testing.assert_allclose(a.T_base_ee, b.T_base_ee, atol=1e-9)  # type: ignore[attr-defined]
        for a, b in zip(expected[1:3], got[1:3], strict=True):  # the presses
            assert a.reason == b.reason and len(a.trace["time_s"]) == len(b.trace["time_s"])  # type: ignore[attr-defined]
            np.testing.assert_array_equal(a.trace["time_s"], b.trace["time_s"])  # type: ignore[attr-defined]
            np.testing.assert_allclose(a.trace["depth"], b.trace["depth"], atol=1e-9)  # type: ignore[attr-defined]
            np.testing.assert_allclose(a.trace["force"], b.trace["force"], atol=1e-6)  # type: ignore[attr-defined]
            assert a.depth == pytest.approx(b.depth, abs=1e-9)  # type: ignore[attr-defined]
    assert stepped.cycles_coasted == 0
    assert coasted.cycles_coasted > 0.5 * coasted.time_s / coasted.cycle_s  # most of it was travel through the air
    np.testing.assert_allclose(stepped.module_forces(), coasted.module_forces(), atol=1e-6)
