"""FRI 1.x datagrams: pure encoding and decoding, no I/O.

Layout (little-endian, float32, 4-byte packing; see docs/hardware-arm.md):

- measurement (KRC -> remote), 916 bytes, datagram id 0x2006:
  header, KRL data, interface state, robot state, robot data;
- command (remote -> KRC), 376 bytes, datagram id 0x1005:
  header, KRL data, robot command.

Decoders check the length, ``packetSize`` and ``datagramId`` of every datagram
and raise :class:`~drivers.errors.FrameError` on a mismatch.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag

import numpy as np

from drivers.errors import ArmFrameError

DEFAULT_PORT = 49938
MSR_DATAGRAM_ID = 0x2006
CMD_DATAGRAM_ID = 0x1005
N_JOINTS = 7

HEADER = struct.Struct("<HHHH")
KRL = struct.Struct("<16f16iHH")
INTERFACE_STATE = struct.Struct("<fHHfffffffI")
ROBOT_STATE = struct.Struct("<HHHH7f")
ROBOT_DATA_FLOATS = 7 + 12 + 7 + 7 + 12 + 12 + 7 + 7 + 6 + 42 + 49 + 7  # 175
ROBOT_DATA = struct.Struct(f"<{ROBOT_DATA_FLOATS}f")
ROBOT_COMMAND = struct.Struct(
    "<I58f"
)  # flags, jntPos 7, cartPos 12, addJntTrq 7, addTcpFT 6, jntStiff 7, jntDamp 7, cartStiff 6, cartDamp 6

MSR_SIZE = HEADER.size + KRL.size + INTERFACE_STATE.size + ROBOT_STATE.size + ROBOT_DATA.size
CMD_SIZE = HEADER.size + KRL.size + ROBOT_COMMAND.size
MSR = struct.Struct("<" + "".join(s.format[1:] for s in (HEADER, KRL, INTERFACE_STATE, ROBOT_STATE, ROBOT_DATA)))
CMD = struct.Struct("<" + "".join(s.format[1:] for s in (HEADER, KRL, ROBOT_COMMAND)))


class FriState(IntEnum):
    OFF = 0
    MON = 1
    CMD = 2


class FriQuality(IntEnum):
    UNACCEPTABLE = 0
    BAD = 1
    OK = 2
    PERFECT = 3


class FriControl(IntEnum):
    OTHER = 0
    POSITION = 1
    CART_IMP = 2
    JNT_IMP = 3


class CmdFlags(IntFlag):
    JNTPOS = 0x0001
    JNTTRQ = 0x0004
    JNTSTIFF = 0x0010
    JNTDAMP = 0x0020
    CARTPOS = 0x0100
    TCPFT = 0x0400
    CARTSTIFF = 0x1000
    CARTDAMP = 0x2000


CART_IMPEDANCE_FLAGS = CmdFlags.CARTPOS | CmdFlags.CARTSTIFF | CmdFlags.CARTDAMP


def _zeros(n: int) -> np.ndarray:
    return np.zeros(n, dtype=np.float32)


@dataclass
class Header:
    send_seq: int = 0  # sendSeqCount, u16
    refl_seq: int = 0  # reflSeqCount: the last sendSeqCount received from the peer
    packet_size: int = 0
    datagram_id: int = 0


@dataclass
class KrlData:
    """The hand-shake channel with the KRL program ($FRI_TO_REA/INT/BOOL, $FRI_FRM_REA/INT/BOOL)."""

    reals: np.ndarray = field(default_factory=lambda: _zeros(16))
    ints: np.ndarray = field(default_factory=lambda: np.zeros(16, dtype=np.int32))
    bools: int = 0  # 16 booleans as bits


@dataclass
class InterfaceState:
    timestamp: float = 0.0  # s
    state: int = FriState.OFF
    quality: int = FriQuality.UNACCEPTABLE
    desired_msr_sample_time: float = 0.001
    desired_cmd_sample_time: float = 0.001
    safety_limits: float = 0.0
    answer_rate: float = 0.0
    latency: float = 0.0
    jitter: float = 0.0
    miss_rate: float = 0.0
    miss_counter: int = 0


@dataclass
class RobotState:
    power: int = 0  # bit per drive
    control: int = FriControl.OTHER
    error: int = 0
    warning: int = 0
    temperature: np.ndarray = field(default_factory=lambda: _zeros(7))


ROBOT_DATA_FIELDS = (
    ("msr_jnt_pos", 7),
    ("msr_cart_pos", 12),
    ("cmd_jnt_pos", 7),
    ("cmd_jnt_pos_fri_offset", 7),
    ("cmd_cart_pos", 12),
    ("cmd_cart_pos_fri_offset", 12),
    ("msr_jnt_trq", 7),
    ("est_ext_jnt_trq", 7),
    ("est_ext_tcp_ft", 6),  # Fx Fy Fz Tz Ty Tx
    ("jacobian", 42),  # 6 x 7, rows X Y Z RZ RY RX
    ("mass_matrix", 49),
    ("gravity", 7),
)


@dataclass
class RobotData:
    msr_jnt_pos: np.ndarray = field(default_factory=lambda: _zeros(7))
    msr_cart_pos: np.ndarray = field(default_factory=lambda: _zeros(12))  # 3 x 4 row-major, metres
    cmd_jnt_pos: np.ndarray = field(default_factory=lambda: _zeros(7))
    cmd_jnt_pos_fri_offset: np.ndarray = field(default_factory=lambda: _zeros(7))
    cmd_cart_pos: np.ndarray = field(default_factory=lambda: _zeros(12))
    cmd_cart_pos_fri_offset: np.ndarray = field(default_factory=lambda: _zeros(12))
    msr_jnt_trq: np.ndarray = field(default_factory=lambda: _zeros(7))
    est_ext_jnt_trq: np.ndarray = field(default_factory=lambda: _zeros(7))
    est_ext_tcp_ft: np.ndarray = field(default_factory=lambda: _zeros(6))
    jacobian: np.ndarray = field(default_factory=lambda: _zeros(42))
    mass_matrix: np.ndarray = field(default_factory=lambda: _zeros(49))
    gravity: np.ndarray = field(default_factory=lambda: _zeros(7))


@dataclass
class MsrPacket:
    header: Header = field(default_factory=Header)
    krl: KrlData = field(default_factory=KrlData)
    interface: InterfaceState = field(default_factory=InterfaceState)
    robot: RobotState = field(default_factory=RobotState)
    data: RobotData = field(default_factory=RobotData)


@dataclass
class RobotCommand:
    flags: int = 0
    jnt_pos: np.ndarray = field(default_factory=lambda: _zeros(7))
    cart_pos: np.ndarray = field(default_factory=lambda: _zeros(12))
    add_jnt_trq: np.ndarray = field(default_factory=lambda: _zeros(7))
    add_tcp_ft: np.ndarray = field(default_factory=lambda: _zeros(6))
    jnt_stiffness: np.ndarray = field(default_factory=lambda: _zeros(7))
    jnt_damping: np.ndarray = field(default_factory=lambda: _zeros(7))
    cart_stiffness: np.ndarray = field(default_factory=lambda: _zeros(6))  # X Y Z (N/m), A B C (N m/rad)
    cart_damping: np.ndarray = field(default_factory=lambda: _zeros(6))  # normalised


@dataclass
class CmdPacket:
    header: Header = field(default_factory=Header)
    krl: KrlData = field(default_factory=KrlData)
    command: RobotCommand = field(default_factory=RobotCommand)


COMMAND_FIELDS = (
    ("jnt_pos", 7),
    ("cart_pos", 12),
    ("add_jnt_trq", 7),
    ("add_tcp_ft", 6),
    ("jnt_stiffness", 7),
    ("jnt_damping", 7),
    ("cart_stiffness", 6),
    ("cart_damping", 6),
)


def _krl_values(krl: KrlData) -> list:
    return [
        *np.asarray(krl.reals, dtype=np.float32).tolist(),
        *np.asarray(krl.ints, dtype=np.int32).tolist(),
        int(krl.bools) & 0xFFFF,
        0,
    ]


def _krl_from(values: tuple) -> KrlData:
    return KrlData(np.asarray(values[0:16], dtype=np.float32), np.asarray(values[16:32], dtype=np.int32), int(values[32]))


def _check(data: bytes, size: int, datagram_id: int, what: str) -> None:
    if len(data) != size:
        raise ArmFrameError(f"FRI {what}: {len(data)} bytes, expected {size}")
    _, _, packet_size, got_id = HEADER.unpack_from(data, 0)
    if packet_size != size:
        raise ArmFrameError(f"FRI {what}: packetSize {packet_size}, expected {size}")
    if got_id != datagram_id:
        raise ArmFrameError(f"FRI {what}: datagramId 0x{got_id:04x}, expected 0x{datagram_id:04x}")


def encode_msr(packet: MsrPacket) -> bytes:
    h, i, r, d = packet.header, packet.interface, packet.robot, packet.data
    robot_data: list[float] = []
    for name, n in ROBOT_DATA_FIELDS:
        values = np.asarray(getattr(d, name), dtype=np.float32).reshape(-1)
        if len(values) != n:
            raise ArmFrameError(f"robot data field {name} needs {n} values, got {len(values)}")
        robot_data.extend(values.tolist())
    return MSR.pack(
        h.send_seq & 0xFFFF, h.refl_seq & 0xFFFF, MSR_SIZE, MSR_DATAGRAM_ID,
        *_krl_values(packet.krl),
        i.timestamp, int(i.state), int(i.quality), i.desired_msr_sample_time, i.desired_cmd_sample_time, i.safety_limits,
        i.answer_rate, i.latency, i.jitter, i.miss_rate, int(i.miss_counter) & 0xFFFFFFFF,
        int(r.power), int(r.control), int(r.error), int(r.warning), *np.asarray(r.temperature, dtype=np.float32).tolist(),
        *robot_data,
    )  # fmt: skip


def decode_msr(data: bytes) -> MsrPacket:
    """Decode a measurement datagram; raises FrameError if it is not one."""
    _check(data, MSR_SIZE, MSR_DATAGRAM_ID, "measurement")
    v = MSR.unpack(data)
    header = Header(*v[0:4])
    krl = _krl_from(v[4:38])
    interface = InterfaceState(*v[38:49])
    robot = RobotState(v[49], v[50], v[51], v[52], np.asarray(v[53:60], dtype=np.float32))
    values = np.asarray(v[60:], dtype=np.float32)
    fields, offset = {}, 0
    for name, n in ROBOT_DATA_FIELDS:
        fields[name] = values[offset : offset + n]
        offset += n
    return MsrPacket(header, krl, interface, robot, RobotData(**fields))


def encode_cmd(packet: CmdPacket) -> bytes:
    h, c = packet.header, packet.command
    values: list[float] = []
    for name, n in COMMAND_FIELDS:
        field_values = np.asarray(getattr(c, name), dtype=np.float32).reshape(-1)
        if len(field_values) != n:
            raise ArmFrameError(f"command field {name} needs {n} values, got {len(field_values)}")
        values.extend(field_values.tolist())
    return CMD.pack(
        h.send_seq & 0xFFFF, h.refl_seq & 0xFFFF, CMD_SIZE, CMD_DATAGRAM_ID, *_krl_values(packet.krl), int(c.flags), *values
    )


def decode_cmd(data: bytes) -> CmdPacket:
    """Decode a command datagram; raises FrameError if it is not one."""
    _check(data, CMD_SIZE, CMD_DATAGRAM_ID, "command")
    v = CMD.unpack(data)
    values = np.asarray(v[39:], dtype=np.float32)
    fields, offset = {}, 0
    for name, n in COMMAND_FIELDS:
        fields[name] = values[offset : offset + n]
        offset += n
    return CmdPacket(Header(*v[0:4]), _krl_from(v[4:38]), RobotCommand(int(v[38]), **fields))


def cart_to_pose(cart: np.ndarray) -> np.ndarray:
    """FRI's 3 x 4 row-major frame (12 floats) -> 4x4 pose (float64, re-orthonormalised against float32 rounding)."""
    T = np.eye(4)
    T[:3, :] = np.asarray(cart, dtype=np.float64).reshape(3, 4)
    u, _, vt = np.linalg.svd(T[:3, :3])
    T[:3, :3] = u @ vt
    return T


def pose_to_cart(T: np.ndarray) -> np.ndarray:
    return np.asarray(T, dtype=np.float64)[:3, :].reshape(-1).astype(np.float32)


def ft_to_wrench(est_ext_tcp_ft: np.ndarray) -> np.ndarray:
    """FRI's (Fx, Fy, Fz, Tz, Ty, Tx) -> (Fx, Fy, Fz, Tx, Ty, Tz)."""
    f = np.asarray(est_ext_tcp_ft, dtype=np.float64)
    return np.array([f[0], f[1], f[2], f[5], f[4], f[3]])


def wrench_to_ft(wrench: np.ndarray) -> np.ndarray:
    w = np.asarray(wrench, dtype=np.float64)
    return np.array([w[0], w[1], w[2], w[5], w[4], w[3]], dtype=np.float32)


def impedance_to_fri(stiffness: tuple[float, ...], damping: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Our (x, y, z, rx, ry, rz) gains -> FRI's (X, Y, Z, A = rz, B = ry, C = rx)."""
    order = [0, 1, 2, 5, 4, 3]
    return np.asarray(stiffness, dtype=np.float32)[order], np.asarray(damping, dtype=np.float32)[order]


def impedance_from_fri(stiffness: np.ndarray, damping: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    order = [0, 1, 2, 5, 4, 3]
    return tuple(float(x) for x in np.asarray(stiffness)[order]), tuple(float(x) for x in np.asarray(damping)[order])


def seq_newer(a: int, b: int) -> bool:
    """Whether u16 sequence number ``a`` comes after ``b`` (modulo 2^16)."""
    return 0 < ((a - b) & 0xFFFF) < 0x8000
