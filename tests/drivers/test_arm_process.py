"""The simulated arm in a child process behaves as the same arm in-process, errors and stops included."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from drivers.arm.base import ImpedanceParams, StopCondition, pose
from drivers.errors import ArmFault, DeviceError, DeviceNotConnected, MotionAborted, SafetyLimitExceeded
from drivers.sim.arm import SimArm
from drivers.sim.arm_process import SimArmProcess
from drivers.sim.catalog import builtin_object
from drivers.sim.world import World

IMPEDANCE = ImpedanceParams(stiffness=(2000.0, 2000.0, 1000.0, 200.0, 200.0, 200.0))
PRESS = StopCondition(force_above=38.0, module_force_above=4.0, skin_force_above=5.0, depth=0.05, timeout=10.0)


def world() -> World:
    w = World()
    w.add(builtin_object("tape"), (0.55, 0.0), 0.2)
    w.raster()  # built before forking: the child then needs no open3d
    return w


def explore(arm: object) -> list[object]:
    arm.set_impedance(IMPEDANCE)  # type: ignore[attr-defined]
    above = pose((0.55, 0.0, 0.08))
    moved = arm.move_to(above, 0.1)  # type: ignore[attr-defined]
    pressed = arm.press(PRESS, 0.02)  # type: ignore[attr-defined]
    back = arm.move_to(above, 0.1)  # type: ignore[attr-defined]
    return [moved, pressed, back]


def test_a_forked_arm_gives_the_in_process_results_bit_for_bit() -> None:
    local = SimArm(world(), seed=3)
    local.connect()
    expected = explore(local)
    remote = SimArmProcess(SimArm(world(), seed=3))
    try:
        remote.connect()
        got = explore(remote)
    finally:
        remote.close()
    assert not remote.alive
    for a, b in zip(expected[::2], got[::2], strict=True):
        np.testing.assert_array_equal(a.T_base_ee, b.T_base_ee)  # type: ignore[attr-defined]
        assert a.time_s == b.time_s  # type: ignore[attr-defined]
    press_a, press_b = expected[1], got[1]
    assert press_a.reason == press_b.reason == "skin_force"  # type: ignore[attr-defined]
    assert press_a.depth == press_b.depth and press_a.max_force == press_b.max_force  # type: ignore[attr-defined]
    np.testing.assert_array_equal(press_a.trace["force"], press_b.trace["force"])  # type: ignore[attr-defined]


def test_settle_advances_the_childs_clock_as_in_process() -> None:
    """An unpaced arm's clock moves only while commanded: a settle is a command, bit for bit the in-process one."""
    local = SimArm(world(), seed=3)
    local.connect()
    expected = [explore(local), local.settle(0.15)]
    remote = SimArmProcess(SimArm(world(), seed=3))
    try:
        remote.connect()
        before = explore(remote)
        settled = remote.settle(0.15)
    finally:
        remote.close()
    assert settled.time_s == pytest.approx(before[-1].time_s + 0.15)  # type: ignore[attr-defined]
    np.testing.assert_array_equal(settled.T_base_ee, expected[1].T_base_ee)
    np.testing.assert_array_equal(settled.wrench, expected[1].wrench)


def test_errors_cross_with_their_types_and_the_arm_goes_on() -> None:
    arm = SimArmProcess(SimArm(world()))
    try:
        arm.connect()
        with pytest.raises(SafetyLimitExceeded):
            arm.move_to(pose((3.0, 0.0, 0.1)), 0.1)  # far outside the workspace
        arm.set_impedance(IMPEDANCE)
        assert arm.move_to(pose((0.55, 0.0, 0.08)), 0.1).fault is None
    finally:
        arm.close()
    with pytest.raises(DeviceNotConnected):
        arm.state()


class _SignallingArm(SimArm):
    """Sets ``running`` (an event shared with the forked child) as a press starts in the child."""

    def __init__(self, *args: object, running: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.running = running

    def press(self, *args: object, **kwargs: object) -> object:  # type: ignore[override]
        self.running.set()  # type: ignore[attr-defined]
        return super().press(*args, **kwargs)  # type: ignore[arg-type]


def test_stop_from_another_thread_interrupts_a_running_press() -> None:
    import multiprocessing

    running = multiprocessing.get_context("fork").Event()
    # Without coasting the arm steps cycle by cycle through free space, so the press below takes seconds of wall time.
    arm = SimArmProcess(_SignallingArm(world(), pacing=False, coasting=False, running=running))
    try:
        arm.connect()
        arm.set_impedance(IMPEDANCE)
        arm.move_to(pose((0.35, 0.0, 0.2)), 0.1)  # above bare table, far from it: a long press in free space
        slow = StopCondition(force_above=38.0, depth=0.15, timeout=100.0)
        outcome: list[BaseException] = []

        def press() -> None:
            try:
                arm.press(slow, speed=0.001)  # 150 s of simulated time: still running when stopped
            except DeviceError as exc:
                outcome.append(exc)

        worker = threading.Thread(target=press)
        worker.start()
        assert running.wait(10.0)  # the press runs in the child
        arm.stop()
        worker.join(30.0)
        assert not worker.is_alive() and len(outcome) == 1 and isinstance(outcome[0], MotionAborted)
        with pytest.raises(ArmFault):
            arm.move_to(pose((0.35, 0.0, 0.2)), 0.1)
        arm.recover()
        assert arm.state().fault is None
    finally:
        arm.close()


def test_stop_has_taken_effect_when_it_returns() -> None:
    # The stop travels beside the calls (to interrupt a running one): the next call must not overtake it.
    arm = SimArmProcess(SimArm(world()))
    try:
        arm.connect()
        for _ in range(30):
            arm.stop()
            assert arm.state().fault == "stopped"
            arm.recover()
            assert arm.state().fault is None
    finally:
        arm.close()


def test_a_paced_arm_stays_in_process() -> None:
    with pytest.raises(DeviceError, match="paced"):
        SimArmProcess(SimArm(World(), pacing=True))


@pytest.mark.parametrize("spin_s", [0.0, 0.01, 5.0])
def test_the_child_waits_for_its_next_call_polling_then_blocking(spin_s: float) -> None:
    import multiprocessing

    from drivers.sim.arm_process import _wait_for_call

    parent, child = multiprocessing.Pipe()
    sender = threading.Timer(0.2, lambda: parent.send(("call", 1)))  # after the short spins have given up
    sender.start()
    try:
        _wait_for_call(child, spin_s=spin_s)
        assert child.poll(0) and child.recv() == ("call", 1)
    finally:
        sender.cancel()
        parent.close()
        child.close()
