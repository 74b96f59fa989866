"""The skin's device protocol and the types every skin backend shares.

A skin is a 6 x 6 grid of optoelectronic force modules over 5 x 5 cm. Each module
has four emitter/detector pairs (2 x 2) whose 12-bit photodetector counts change
with the deformation of the elastic layer above them; a per-module calibration
maps the four counts to a 3-axis force in the skin frame (see docs/architecture.md).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

N_ROWS = 6
N_COLS = 6
N_MODULES = N_ROWS * N_COLS
N_CHANNELS = 4  # emitter/detector pairs per module
SKIN_SIDE_M = 0.050  # sensing surface, 5 x 5 cm
MODULE_PITCH_M = SKIN_SIDE_M / N_COLS
COUNTS_MAX = 4095  # 12-bit ADC


# Default mounting of the skin on the arm's flange: sensing surface 35 mm out along the flange's z axis,
# axes aligned with the flange's. With the tool pointing down (TOOL_DOWN in drivers.arm.base) the skin
# faces base -z, the pressing direction.
DEFAULT_T_EE_SKIN = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.035], [0.0, 0.0, 0.0, 1.0]]
)


def nominal_module_positions(pitch_m: float = MODULE_PITCH_M) -> np.ndarray:
    """Module centres in the skin frame, ``(36, 3)`` metres, index ``row * 6 + col``."""
    rows, cols = np.divmod(np.arange(N_MODULES), N_COLS)
    return np.column_stack(
        [(cols - (N_COLS - 1) / 2) * pitch_m, (rows - (N_ROWS - 1) / 2) * pitch_m, np.zeros(N_MODULES)]
    )


class ForceCalibration(Protocol):
    """What a skin driver needs from a calibration: plain data, no import of :mod:`calibration`."""

    @property
    def serial_number(self) -> str:
        """Serial number of the skin this calibration belongs to (read-only is enough)."""
        ...

    def counts_to_force(self, counts: np.ndarray) -> np.ndarray:
        """Map raw counts ``(..., 36, 4)`` to forces ``(..., 36, 3)`` in newtons (skin frame)."""
        ...


@dataclass(frozen=True)
class SkinIdentity:
    serial_number: str
    firmware_version: str
    n_modules: int


@dataclass(frozen=True)
class SkinFrame:
    """One sample of the whole skin."""

    sequence: int  # device sequence counter (wraps as the wire format says)
    device_time_us: int  # device clock, microseconds
    host_time_ns: int  # time.monotonic_ns() when the host decoded the frame
    counts: np.ndarray  # (36, 4) uint16 raw photodetector counts
    forces: np.ndarray | None  # (36, 3) float64 N, skin frame: the device's, or a calibration's (calibration.skin_forces)
    status: int = 0  # device status bits (see docs/skin-protocol.md)

    def force_norms(self) -> np.ndarray:
        """Per-module force norm ``(36,)`` in newtons; requires calibrated forces."""
        if self.forces is None:
            raise ValueError("frame has no calibrated forces")
        return np.linalg.norm(self.forces, axis=1)


@dataclass
class SkinCounters:
    """Link health counters, monotonically increasing over a driver's life."""

    frames: int = 0
    crc_errors: int = 0
    sequence_gaps: int = 0  # frames missing according to the sequence counter
    resyncs: int = 0  # times the decoder had to drop bytes to find the next frame
    reconnects: int = 0
    extra: dict[str, int] = field(default_factory=dict)


FrameCallback = Callable[[SkinFrame], None]
RawListener = Callable[[int, Any], None]  # (host_time_ns, bytes for serial | can.Message for CAN)


@runtime_checkable
class Skin(Protocol):
    """A tactile skin, live, simulated or replayed; all backends implement all of it."""

    def connect(self) -> None: ...

    def close(self) -> None: ...

    def __enter__(self) -> Skin: ...

    def __exit__(self, *exc: object) -> None: ...

    def identify(self) -> SkinIdentity: ...

    def frames(self, timeout: float | None = None) -> Iterator[SkinFrame]:
        """Yield frames as they arrive; raises DeviceTimeout if none arrives within ``timeout`` s."""
        ...

    def add_listener(self, callback: FrameCallback) -> None: ...

    def remove_listener(self, callback: FrameCallback) -> None: ...

    def add_raw_listener(self, callback: RawListener) -> None:
        """Call ``callback(host_time_ns, chunk)`` for every raw chunk before decoding: the recording hook."""
        ...

    def remove_raw_listener(self, callback: RawListener) -> None: ...

    def latest(self) -> SkinFrame | None: ...

    def wait_frames(self, n: int, timeout: float) -> list[SkinFrame]:
        """Return the next ``n`` frames decoded after the call (seconds timeout)."""
        ...

    @property
    def counters(self) -> SkinCounters: ...
