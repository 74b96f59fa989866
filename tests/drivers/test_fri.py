from __future__ import annotations

import socket
import struct
import threading
from collections.abc import Iterator

import numpy as np
import pytest

from drivers.arm.base import SafetyLimits, StopCondition, pose
from drivers.arm.config import ArmConfig, make_arm
from drivers.arm.fri.client import FriArm
from drivers.arm.fri.jobs import CommandGuard
from drivers.arm.fri.packets import (
    CART_IMPEDANCE_FLAGS,
    CMD_DATAGRAM_ID,
    CMD_SIZE,
    HEADER,
    INTERFACE_STATE,
    KRL,
    MSR_DATAGRAM_ID,
    MSR_SIZE,
    ROBOT_COMMAND,
    ROBOT_DATA,
    ROBOT_STATE,
    CmdPacket,
    FriQuality,
    FriState,
    MsrPacket,
    cart_to_pose,
    decode_cmd,
    decode_msr,
    encode_cmd,
    encode_msr,
    ft_to_wrench,
    impedance_from_fri,
    impedance_to_fri,
    pose_to_cart,
    seq_newer,
    wrench_to_ft,
)
from drivers.errors import ArmFault, DeviceTimeout, FrameError, SafetyLimitExceeded
from drivers.sim.arm import SimArm
from drivers.sim.krc import KrcSim, quality_from_rate
from drivers.sim.world import World


def test_struct_sizes_match_fri_1() -> None:
    assert (HEADER.size, KRL.size, INTERFACE_STATE.size, ROBOT_STATE.size, ROBOT_DATA.size) == (8, 132, 40, 36, 700)
    assert ROBOT_COMMAND.size == 236
    assert MSR_SIZE == 916 and CMD_SIZE == 376
    assert (MSR_DATAGRAM_ID, CMD_DATAGRAM_ID) == (0x2006, 0x1005)
    assert int(CART_IMPEDANCE_FLAGS) == 0x3100


def test_measurement_round_trip_and_field_offsets() -> None:
    packet = MsrPacket()
    packet.header.send_seq, packet.header.refl_seq = 65535, 17
    packet.krl.ints[0], packet.krl.reals[15], packet.krl.bools = 1, 2.5, 0x8001
    packet.interface.timestamp, packet.interface.state, packet.interface.quality = 12.25, FriState.CMD, FriQuality.OK
    packet.interface.miss_counter = 123456
    T = pose((0.5, -0.1, 0.3))
    packet.data.msr_cart_pos = pose_to_cart(T)
    packet.data.est_ext_tcp_ft = np.array([1, 2, 3, 4, 5, 6], dtype=np.float32)
    packet.data.gravity = np.arange(7, dtype=np.float32)
    data = encode_msr(packet)
    assert len(data) == 916
    assert struct.unpack_from("<HHHH", data, 0) == (65535, 17, 916, 0x2006)
    assert struct.unpack_from("<i", data, 8 + 64)[0] == 1  # intData[0] after 16 reals
    assert struct.unpack_from("<f", data, 140)[0] == 12.25  # interface timestamp right after the KRL block
    assert struct.unpack_from("<7f", data, 916 - 28) == tuple(float(x) for x in range(7))  # gravity is last
    back = decode_msr(data)
    assert back.header.send_seq == 65535 and back.krl.bools == 0x8001 and back.krl.reals[15] == 2.5
    assert back.interface.miss_counter == 123456 and back.interface.state == FriState.CMD
    assert cart_to_pose(back.data.msr_cart_pos) == pytest.approx(T, abs=1e-6)
    assert ft_to_wrench(back.data.est_ext_tcp_ft) == pytest.approx([1, 2, 3, 6, 5, 4])
    assert wrench_to_ft(ft_to_wrench(back.data.est_ext_tcp_ft)) == pytest.approx([1, 2, 3, 4, 5, 6])


def test_command_round_trip_and_gain_order() -> None:
    packet = CmdPacket()
    packet.header.refl_seq = 99
    stiffness, damping = impedance_to_fri((2000, 2100, 300, 10, 20, 30), (0.7, 0.7, 0.5, 0.1, 0.2, 0.3))
    assert stiffness.tolist() == [2000, 2100, 300, 30, 20, 10]  # A = rz, B = ry, C = rx
    packet.command.flags = int(CART_IMPEDANCE_FLAGS)
    packet.command.cart_stiffness, packet.command.cart_damping = stiffness, damping
    data = encode_cmd(packet)
    assert len(data) == 376 and struct.unpack_from("<I", data, 140)[0] == 0x3100
    back = decode_cmd(data)
    assert back.header.refl_seq == 99
    k, d = impedance_from_fri(back.command.cart_stiffness, back.command.cart_damping)
    assert k == pytest.approx((2000, 2100, 300, 10, 20, 30)) and d == pytest.approx((0.7, 0.7, 0.5, 0.1, 0.2, 0.3))


def test_decoders_reject_wrong_datagrams() -> None:
    msr = encode_msr(MsrPacket())
    with pytest.raises(FrameError):
        decode_msr(msr[:-4])
    with pytest.raises(FrameError):
        decode_cmd(msr)
    wrong_id = bytearray(msr)
    struct.pack_into("<H", wrong_id, 6, 0x1005)
    with pytest.raises(FrameError):
        decode_msr(bytes(wrong_id))
    wrong_size = bytearray(msr)
    struct.pack_into("<H", wrong_size, 4, 900)
    with pytest.raises(FrameError):
        decode_msr(bytes(wrong_size))
    with pytest.raises(FrameError):
        decode_cmd(b"\x00" * 376)


def test_sequence_arithmetic_and_quality() -> None:
    assert seq_newer(1, 0) and seq_newer(0, 65535) and not seq_newer(5, 5) and not seq_newer(65535, 0)
    assert quality_from_rate(1.0) == FriQuality.PERFECT and quality_from_rate(0.95) == FriQuality.OK
    assert quality_from_rate(0.8) == FriQuality.BAD and quality_from_rate(0.1) == FriQuality.UNACCEPTABLE


def test_command_guard_clamps_steps_and_refuses_the_outside() -> None:
    guard = CommandGuard(SafetyLimits(max_speed=0.25), max_step=0.0005, max_rotation_step=0.002)
    start = pose((0.5, 0.0, 0.2))
    out, clamped = guard.apply(start, pose((0.5, 0.0, 0.1)), 0.001)
    assert clamped and out[2, 3] == pytest.approx(0.2 - 0.25 * 0.001 * 1.05)  # velocity limit (+5 % for timing jitter)
    out, clamped = guard.apply(start, pose((0.5, 0.0, 0.19995)), 0.001)
    assert not clamped and out[2, 3] == pytest.approx(0.19995)
    with pytest.raises(SafetyLimitExceeded):
        guard.apply(start, pose((0.5, 0.0, -0.1)), 0.001)


@pytest.fixture()
def fri_pair() -> Iterator[tuple[FriArm, KrcSim, SimArm]]:
    sim = SimArm(World())
    sim.connect()
    # Generous timeouts: the suite shares two cores, and the lockstep KRC waits for every answer anyway.
    fri = make_arm(ArmConfig(type="fri", fri_host="127.0.0.1", fri_port=0, connect_timeout=10.0, link_timeout=5.0))
    assert isinstance(fri, FriArm)
    port = fri.bind()
    krc = KrcSim(sim, ("127.0.0.1", port))
    krc.start()
    try:
        fri.connect()
        yield fri, krc, sim
    finally:
        fri.close()
        krc.stop()
    assert krc.error is None


def test_monitor_command_stop_exchange(fri_pair: tuple[FriArm, KrcSim, SimArm]) -> None:
    fri, krc, sim = fri_pair
    assert fri.fri_state == FriState.MON and fri.counters.commands == 0
    fri.request_command_mode()
    assert krc.state == FriState.CMD and krc.quality == FriQuality.PERFECT
    held = sim.state().T_base_ee_commanded
    with pytest.raises(SafetyLimitExceeded):
        fri.move_to(pose((1.5, 0.0, 0.2)), 0.1)  # outside the workspace: refused before any setpoint is sent
    with pytest.raises(SafetyLimitExceeded):
        fri.move_to(pose((0.55, 0.0, 0.2)), 0.5)  # above max_speed
    assert sim.state().T_base_ee_commanded == pytest.approx(held, abs=1e-6)
    state = fri.move_to(pose((0.55, 0.0, 0.10)), 0.1)
    assert state.T_base_ee[:3, 3] == pytest.approx([0.55, 0.0, 0.10], abs=5e-4)
    assert sim.state().T_base_ee_commanded[:3, 3] == pytest.approx([0.55, 0.0, 0.10], abs=1e-6)
    result = fri.press(StopCondition(force_above=5.0, depth=0.09), speed=0.02)
    assert result.reason == "force" and result.max_force > 5.0
    assert result.state.wrench[2] > 5.0  # measured through estExtTcpFT, in the base frame
    fri.request_monitor_mode()
    assert krc.state == FriState.MON
    commands = fri.counters.commands
    sent = krc.counters.sent
    assert krc.wait_for(lambda k: k.counters.sent > sent + 20, 10.0)
    assert fri.counters.commands == commands  # monitor mode: no more commanded setpoints
    assert fri.state().fault is None  # a requested stop of command mode is not a fault
    # Sequence echo: every answer the KRC received matched the measurement it answered (one measurement
    # sent before the client's thread ran may be answered after the KRC gave up on it).
    assert krc.counters.stale <= 1 and krc.counters.malformed == 0
    assert krc.counters.answered >= krc.counters.sent - 2
    assert krc.counters.commands_applied > 100 and fri.counters.late == 0 and fri.counters.gaps == 0


def test_late_and_malformed_packets_are_survived(fri_pair: tuple[FriArm, KrcSim, SimArm]) -> None:
    fri, krc, _ = fri_pair
    old = MsrPacket()
    old.header.send_seq = (krc.counters.sent - 5) & 0xFFFF  # a stale measurement, five cycles old
    krc.send_raw(encode_msr(old))
    krc.send_raw(b"\x01\x02garbage")
    krc.send_raw(encode_cmd(CmdPacket()))  # a datagram of the wrong kind
    assert krc.wait_for(lambda k: fri.counters.late >= 1 and fri.counters.malformed >= 2, 10.0)
    packets = fri.counters.packets
    assert krc.wait_for(lambda k: fri.counters.packets > packets + 20, 10.0)  # still answering
    fri.request_command_mode()
    assert fri.move_to(pose((0.55, 0.0, 0.2)), 0.1).T_base_ee[2, 3] == pytest.approx(0.2, abs=5e-4)


def test_quality_drop_stops_commanding(fri_pair: tuple[FriArm, KrcSim, SimArm]) -> None:
    fri, krc, _ = fri_pair
    fri.request_command_mode()
    errors: list[BaseException] = []

    def press() -> None:
        try:
            fri.press(StopCondition(depth=0.1, timeout=60.0), speed=0.001)
        except BaseException as exc:
            errors.append(exc)

    worker = threading.Thread(target=press)
    worker.start()
    applied = krc.counters.commands_applied
    assert krc.wait_for(lambda k: fri.moving and k.counters.commands_applied > applied + 50, 10.0)
    krc.force_quality(FriQuality.UNACCEPTABLE)
    worker.join(10.0)
    assert not worker.is_alive() and len(errors) == 1 and isinstance(errors[0], ArmFault)
    assert krc.state == FriState.MON
    commands = fri.counters.commands
    sent = krc.counters.sent
    assert krc.wait_for(lambda k: k.counters.sent > sent + 20, 10.0)
    assert fri.counters.commands == commands
    with pytest.raises(ArmFault):
        fri.move_to(pose((0.55, 0.0, 0.2)), 0.1)
    krc.force_quality(None)
    fri.recover()
    fri.request_command_mode()
    assert fri.move_to(pose((0.55, 0.0, 0.2)), 0.1).fault is None


def test_answers_echo_the_measurement_sequence() -> None:
    fri = FriArm(host="127.0.0.1", port=0, connect_timeout=5.0)
    port = fri.bind()
    krc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    krc.bind(("127.0.0.1", 0))
    krc.settimeout(5.0)
    try:
        packet = MsrPacket()
        packet.interface.state = FriState.MON
        packet.data.msr_cart_pos = pose_to_cart(pose((0.5, 0.0, 0.3)))
        packet.header.send_seq = 1234
        started = threading.Thread(target=fri.connect)
        started.start()
        krc.sendto(encode_msr(packet), ("127.0.0.1", port))
        answer = decode_cmd(krc.recv(4096))
        started.join(5.0)
        assert answer.header.refl_seq == 1234
        assert cart_to_pose(answer.command.cart_pos) == pytest.approx(pose((0.5, 0.0, 0.3)), abs=1e-6)  # monitor: measured
        packet.header.send_seq = 1235
        krc.sendto(encode_msr(packet), ("127.0.0.1", port))
        second = decode_cmd(krc.recv(4096))
        assert second.header.refl_seq == 1235 and second.header.send_seq == answer.header.send_seq + 1
    finally:
        fri.close()
        krc.close()


def test_connect_times_out_without_a_krc() -> None:
    fri = FriArm(host="127.0.0.1", port=0, connect_timeout=0.2)
    with pytest.raises(DeviceTimeout):
        fri.connect()
