from __future__ import annotations

import numpy as np
import pytest

from drivers.arm.base import ImpedanceParams, SafetyLimits, StopCondition, pose
from drivers.arm.motion import (
    PressMonitor,
    TrapezoidProfile,
    check_pose,
    check_press,
    rotation_exp,
    rotation_log,
    validate_impedance,
)
from drivers.errors import ConfigError, SafetyLimitExceeded


@pytest.mark.parametrize(("distance", "speed"), [(0.2, 0.1), (0.01, 0.1), (0.0005, 0.25)])
def test_trapezoid_never_exceeds_the_commanded_speed_and_arrives(distance: float, speed: float) -> None:
    start, goal = pose((0.5, 0.0, 0.3)), pose((0.5 + distance, 0.0, 0.3))
    profile = TrapezoidProfile(start, goal, speed, acceleration=0.5)
    t = np.arange(0.0, profile.duration + 0.01, 0.001)
    x = np.array([profile.at(ti)[0, 3] for ti in t])
    v = np.diff(x) / 0.001
    assert v.max() <= speed * (1 + 1e-9) and v.min() >= -1e-12
    assert x[0] == pytest.approx(0.5) and x[-1] == pytest.approx(0.5 + distance)
    assert np.abs(np.diff(v)).max() / 0.001 <= 0.5 * 1.01  # acceleration bounded


def test_rotation_moves_slerp_and_respect_angular_speed() -> None:
    R = rotation_exp(np.array([0.0, 0.0, 0.6])) @ np.diag([1.0, -1.0, -1.0])
    profile = TrapezoidProfile(pose((0.5, 0.0, 0.3)), pose((0.5, 0.0, 0.3), R), 0.1, angular_speed=0.5)
    assert profile.duration >= 0.6 / 0.5  # a pure rotation is timed by the angular speed
    half = profile.at(profile.duration / 2)[:3, :3]
    assert np.linalg.norm(rotation_log(half @ np.diag([1.0, -1.0, -1.0]).T)) == pytest.approx(0.3, abs=1e-6)
    assert rotation_exp(rotation_log(R)) == pytest.approx(R)


def test_checks_reject_bad_commands() -> None:
    limits = SafetyLimits()
    with pytest.raises(ConfigError):
        check_pose(np.eye(3), limits)
    bad = pose((0.5, 0.0, 0.3))
    bad[:3, :3] *= 2.0
    with pytest.raises(ConfigError):
        check_pose(bad, limits)
    with pytest.raises(SafetyLimitExceeded):
        check_pose(pose((0.5, 0.0, 0.7)), limits)
    start = np.array([0.5, 0.0, 0.1])
    with pytest.raises(ConfigError):
        check_press(StopCondition(), 0.01, (0.0, 0.0, 0.0), limits, start, None, False)
    with pytest.raises(ConfigError):
        check_press(StopCondition(module_force_above=1.0), 0.01, (0.0, 0.0, -1.0), limits, start, None, False)
    direction, travel = check_press(StopCondition(depth=None), 0.01, (0.0, 0.0, -2.0), limits, start, None, False)
    assert direction == pytest.approx([0, 0, -1]) and travel == pytest.approx(0.1)  # down to the box's floor
    with pytest.raises(ConfigError):
        validate_impedance(ImpedanceParams(damping=(0.7, 0.7, 0.7, 0.7, 0.7, 1.5)))
    with pytest.raises(ConfigError):
        validate_impedance(ImpedanceParams(stiffness=(2000, 2000, 300, 200, 200, 400)))


def test_press_monitor_reasons_in_priority_order() -> None:
    limits = SafetyLimits(max_force=20.0)
    stop = StopCondition(force_above=5.0, module_force_above=1.0, skin_force_above=3.0, depth=0.01, timeout=1.0)
    monitor = PressMonitor(stop, np.array([0.5, 0.0, 0.1]), np.array([0.0, 0.0, -1.0]), 0.01, limits)
    assert monitor.check_force(np.array([0, 0, 4.0, 0, 0, 0])) is None
    assert monitor.check_force(np.array([0, 0, 25.0, 0, 0, 0])) == "force_limit"
    assert monitor.check_force(np.array([0, 3.0, 4.5, 0, 0, 0])) == "force"
    assert monitor.max_force == pytest.approx(25.0)
    forces = np.zeros((36, 3))
    forces[:, 2] = -0.1
    assert monitor.check_skin(forces) == "skin_force"  # 3.6 N in total, no module above 1 N
    forces[7, 2] = -1.2
    assert monitor.check_skin(forces) == "module_force"
    assert monitor.check_motion(np.array([0.5, 0.0, 0.095]), 0.5, False, False) is None
    assert monitor.depth == pytest.approx(0.005)
    assert monitor.check_motion(np.array([0.5, 0.0, 0.095]), 0.5, True, True) == "depth"  # held short of the depth
    assert monitor.check_motion(np.array([0.5, 0.0, 0.089]), 0.5, False, False) == "depth"
    assert monitor.check_motion(np.array([0.5, 0.0, 0.095]), 1.0, False, False) == "timeout"


def test_profile_positions_of_many_times_are_those_of_one_at_a_time() -> None:
    start, goal = pose((0.5, 0.0, 0.1)), pose((0.53, -0.02, 0.06))
    for speed in (0.1, 0.01, 1.0):  # trapezoid, long cruise, triangle
        profile = TrapezoidProfile(start, goal, speed)
        times = np.concatenate([[0.0, -0.001], np.arange(1, int(profile.duration * 1000) + 50) * 0.001])
        one_by_one = np.array([profile.position_at(float(t), np.empty(3)) for t in times])
        np.testing.assert_array_equal(profile.positions_at(times), one_by_one)
    still = TrapezoidProfile(start, start, 0.1)
    np.testing.assert_array_equal(still.positions_at(np.array([0.0, 0.5])), [start[:3, 3]] * 2)


def test_press_monitor_over_many_unloaded_cycles_ends_where_cycle_by_cycle_does() -> None:
    limits = SafetyLimits()
    down = np.array([0.0, 0.0, -1.0])
    z = 0.1 - np.arange(1, 301) * 1e-4  # 0.1 mm per cycle, 30 mm in all
    positions = np.column_stack([np.full(300, 0.5), np.zeros(300), z])
    elapsed = np.arange(1, 301) * 0.001
    cases = [  # (stop, setpoint done from this cycle on, at rest from this cycle on)
        (StopCondition(force_above=38.0, depth=0.012, timeout=5.0), 300, 300),  # depth
        (StopCondition(force_above=38.0, depth=0.05, timeout=0.25), 300, 300),  # timeout first
        (StopCondition(force_above=38.0, depth=0.05, timeout=5.0), 100, 150),  # held short: done and at rest
        (StopCondition(force_above=38.0, depth=0.05, timeout=5.0), 300, 300),  # nothing ends it
    ]
    for stop, done_from, rest_from in cases:
        done, rest = np.arange(300) >= done_from, np.arange(300) >= rest_from
        stepwise = PressMonitor(stop, np.array([0.5, 0.0, 0.1]), down, 0.05, limits)
        expected = None
        for i in range(300):
            reason = stepwise.check_motion(positions[i], float(elapsed[i]), bool(done[i]), bool(rest[i]))
            if reason is not None:
                expected = (i, reason)
                break
        batch = PressMonitor(stop, np.array([0.5, 0.0, 0.1]), down, 0.05, limits)
        depths, first, reason = batch.check_motion_many(positions, elapsed, done, rest)
        assert (None if first is None else (first, reason)) == expected
        assert batch.depth == pytest.approx(stepwise.depth, abs=1e-15)
        assert depths[:10] == pytest.approx(np.arange(1, 11) * 1e-4)
    assert PressMonitor(cases[0][0], np.zeros(3), down, 0.05, limits).unloaded_cannot_stop()
