"""The simulated skin in a child process, fed by a force board, read by the real serial driver."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.errors import ConfigError
from drivers.sim.arm import SimArm
from drivers.sim.skin_driver import open_simulated_skin
from drivers.sim.skin_process import ForceBoard, SkinProcess
from drivers.sim.world import World
from drivers.skin.serial_skin import SerialSkin


def pattern() -> np.ndarray:
    forces = np.zeros((36, 3))
    forces[14] = (0.5, -0.3, -4.0)
    forces[21] = (0.0, 0.0, -1.5)
    return forces


def test_board_gives_skin_frame_forces_of_what_was_written() -> None:
    board = ForceBoard()
    try:
        rotation = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # skin turned 90 deg about z
        board.write(pattern(), rotation)
        np.testing.assert_array_equal(board.read(), pattern() @ rotation)
        board.write(2 * pattern())  # the rotation stays until it changes
        np.testing.assert_array_equal(board.read(), 2 * pattern() @ rotation)
        reader = ForceBoard(board.path)  # another mapping of the same file, as the device process opens it
        np.testing.assert_array_equal(reader.read(), 2 * pattern() @ rotation)
        reader.close()
    finally:
        board.close()


def test_device_process_streams_the_board_through_the_serial_driver() -> None:
    board = ForceBoard()
    board.write(pattern(), np.eye(3))
    link = {"content": "counts+forces", "rate_hz": 150, "timeout": 2.0}
    try:
        with open_simulated_skin(board, process=True, link=link, noise_counts=0.0, seed=5) as (skin, device):
            assert isinstance(skin, SerialSkin) and isinstance(device, SkinProcess)
            assert skin.identify().serial_number == device.model.serial_number == "SK-5C000005"
            frames = skin.wait_frames(5, timeout=5.0)
            expected_counts = device.model.force_to_counts(pattern())
            for frame in frames:
                assert np.array_equal(frame.counts, expected_counts)
                assert frame.forces is not None
                np.testing.assert_allclose(frame.forces, pattern(), atol=0.03)
            board.write(np.zeros((36, 3)))
            # Frames sampled after the change carry it (skip any already on the wire).
            later = skin.wait_frames(20, timeout=5.0)[-1]
            assert later.forces is not None and np.abs(later.forces).max() < 0.03
            process = device._process
        assert process is not None and not process.is_alive()  # the child ends with the driver
    finally:
        board.close()


def test_simulated_arm_publishes_its_pad_forces_to_the_board() -> None:
    from drivers.arm.base import ImpedanceParams, StopCondition, pose

    world = World()
    arm = SimArm(world)
    board = ForceBoard()
    try:
        arm.connect()
        arm.publish_forces_to(board)
        arm.set_impedance(ImpedanceParams(stiffness=(2000, 2000, 1000, 200, 200, 200)))
        arm.move_to(pose((0.55, 0.0, 0.06)), 0.1)
        assert np.abs(board.read()).max() == 0.0  # in free space
        arm.press(StopCondition(force_above=38.0, skin_force_above=10.0, depth=0.05, timeout=10.0), 0.02)
        # After the command the board holds the arm's last cycle, in the skin frame, whatever the throttle skipped.
        np.testing.assert_array_equal(board.read(), arm.module_forces())
        assert -board.read()[:, 2].sum() > 10.0
    finally:
        arm.publish_forces_to(None)
        board.close()


def test_a_callable_force_source_cannot_cross_processes() -> None:
    with pytest.raises(ConfigError, match="ForceBoard"):
        SkinProcess(pattern)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="pty"):
        with open_simulated_skin(process=True, transport="can"):
            pass
