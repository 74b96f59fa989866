"""Watching a live skin: link statistics and a terminal heatmap of the 6 x 6 modules (used by ``vtac skin``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from drivers.errors import DeviceError, DeviceTimeout, SkinFrameError, SkinTimeout
from drivers.skin.base import N_COLS, N_ROWS, SkinFrame
from drivers.skin.stream import StreamingSkin


@dataclass
class MonitorSummary:
    frames: int
    seconds: float
    rate: float  # frames per second over the run
    crc_errors: int
    gaps: int
    resyncs: int
    reconnects: int
    link_errors: int  # typed errors the stream raised and the monitor survived
    max_force_N: float | None  # largest module force norm seen (None without forces)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def require_frames(self, source: str) -> None:
        """Raise unless at least one valid frame arrived: a run of only corrupted frames or silence is a failure.

        Raises
        ------
        FrameError
            Bytes arrived but no frame decoded (CRC errors, resyncs): a wrong baud rate, protocol or cable.
        DeviceTimeout
            Nothing arrived at all.
        """
        if self.frames:
            return
        if self.crc_errors or self.resyncs or self.link_errors:
            raise SkinFrameError(
                f"{source}: no valid frame in {self.seconds:g} s ({self.crc_errors} CRC errors, {self.resyncs} resyncs, "
                f"{self.link_errors} link errors): the stream is corrupted (baud rate, protocol or cable?)"
            )
        raise SkinTimeout(f"{source}: no frame in {self.seconds:g} s; is the skin powered and streaming?")


def module_activity(frame: SkinFrame, rest_counts: np.ndarray | None) -> tuple[np.ndarray, str]:
    """What the heatmap shows per module: force norm (N) when the frame has forces, else the mean count drop from rest."""
    if frame.forces is not None:
        return frame.force_norms(), "N"
    if rest_counts is None:
        return np.zeros(frame.counts.shape[0]), "counts"
    return np.abs(rest_counts - frame.counts.astype(np.float64)).mean(axis=1), "counts"


def run_monitor(
    skin: StreamingSkin, seconds: float | None, on_frame: Callable[[SkinFrame], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> MonitorSummary:
    """Read ``skin`` for ``seconds`` (until ``stop()`` when ``None``), surviving link errors; summary at the end."""
    start = time.monotonic()
    deadline = None if seconds is None else start + seconds
    frames = link_errors = 0
    max_force: float | None = None
    while (deadline is None or time.monotonic() < deadline) and not (stop and stop()):
        remaining = skin._timeout if deadline is None else max(min(deadline - time.monotonic(), skin._timeout), 0.01)
        try:
            for frame in skin.frames(timeout=remaining):
                frames += 1
                if frame.forces is not None:
                    peak = float(frame.force_norms().max())
                    max_force = peak if max_force is None else max(max_force, peak)
                if on_frame is not None:
                    on_frame(frame)
                if (deadline is not None and time.monotonic() >= deadline) or (stop and stop()):
                    break
            else:
                break  # a replay ended
        except DeviceTimeout:
            if deadline is not None and time.monotonic() >= deadline:
                break
            link_errors += 1
        except DeviceError:
            link_errors += 1
    elapsed = time.monotonic() - start
    counters = skin.counters
    return MonitorSummary(
        frames=frames, seconds=round(elapsed, 3), rate=round(frames / elapsed, 2) if elapsed > 0 else 0.0,
        crc_errors=counters.crc_errors, gaps=counters.sequence_gaps, resyncs=counters.resyncs,
        reconnects=counters.reconnects, link_errors=link_errors, max_force_N=max_force,
    )


class Heatmap:
    """A rich renderable of the latest frame: module activity on the 6 x 6 grid, frame rate, link counters."""

    def __init__(self, skin: StreamingSkin, full_scale: float = 10.0) -> None:
        self.skin = skin
        self.full_scale = full_scale
        self._rest: np.ndarray | None = None
        self._times: list[float] = []

    def update(self, frame: SkinFrame) -> None:
        if self._rest is None:
            self._rest = frame.counts.astype(np.float64)  # tare on the first frame when there are no forces
        now = time.monotonic()
        self._times.append(now)
        while self._times and now - self._times[0] > 1.0:
            self._times.pop(0)

    def __rich__(self) -> Any:
        from rich.table import Table
        from rich.text import Text

        frame = self.skin.latest()
        table = Table(show_header=False, show_edge=True, box=None, padding=(0, 1))
        if frame is None:
            return Text("waiting for the first frame ...")
        values, unit = module_activity(frame, self._rest)
        scale = self.full_scale if unit == "N" else 1000.0
        for row in range(N_ROWS - 1, -1, -1):  # +y up, like the skin frame seen from its sensing side
            cells = []
            for col in range(N_COLS):
                v = float(values[row * N_COLS + col])
                level = min(max(v / scale, 0.0), 1.0)
                shade = int(40 + 215 * level)
                cells.append(Text(f"{v:6.2f}" if unit == "N" else f"{v:6.0f}", style=f"black on rgb({shade},{shade // 3},40)"))
            table.add_row(*cells)
        c = self.skin.counters
        label = "force norm, N" if unit == "N" else "count drop from the first frame"
        grid = Table.grid()
        grid.add_row(table)
        grid.add_row(Text(f"{label}; {len(self._times)} frames/s, seq {frame.sequence}, status 0x{frame.status:04X}"))
        grid.add_row(Text(f"crc errors {c.crc_errors}, gaps {c.sequence_gaps}, resyncs {c.resyncs}, reconnects {c.reconnects}"))
        return grid
