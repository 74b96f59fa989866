"""Reading skin frames that are known to reflect a new state (a load applied, a pose reached).

Between a change in the world and the first frame that reflects it lie the device's sample period and the
link's queueing; on a loaded host the reader thread may also deliver a burst of old frames late. The
device clock of each frame says when it was sampled: :class:`FrameClock` maps it to host time, and
:func:`frames_after` keeps only frames sampled after a given host time.
"""

from __future__ import annotations

import time

import numpy as np

from calibration.errors import NotCalibratedError
from drivers.errors import DeviceTimeout
from drivers.skin.base import Skin, SkinFrame


class FrameClock:
    """Maps a skin frame's device time to the host time at which it was sampled.

    ``host_ns ~= scale * device_us + offset``: the scale from the span of the frames seen, the offset from
    their lower envelope (the frames with the least transport latency). A load change at host time ``t``
    is then seen by the frames sampled after ``t``, whatever the link's queueing or the reader thread's
    scheduling delays. The estimate is late by the link's minimum latency, so callers keep a margin.
    """

    def __init__(self, window: int = 2000) -> None:
        self.window = window
        self._device_us: list[int] = []
        self._host_ns: list[int] = []
        self.scale = 1000.0  # ns per device us until measured
        self.period_ns = 0.0  # median host-time spacing of consecutive samples
        self._offset: float | None = None

    def observe(self, device_us: int, host_ns: int) -> None:
        if self._device_us and device_us <= self._device_us[-1]:
            self._device_us.clear()  # device clock wrapped or the device rebooted: start over
            self._host_ns.clear()
        self._device_us.append(device_us)
        self._host_ns.append(host_ns)
        if len(self._device_us) > 2 * self.window:
            del self._device_us[: self.window]
            del self._host_ns[: self.window]
        self._offset = None

    def _fit(self) -> float:
        if self._offset is None:
            dev = np.asarray(self._device_us, dtype=np.float64)
            host = np.asarray(self._host_ns, dtype=np.float64)
            if dev.size >= 10 and dev[-1] > dev[0]:
                # Lower envelope: a line under the fastest-delivered frames. Start from the end-to-end slope,
                # then refit on the band of least latency until the slope settles; an error in the slope
                # would grow with the span of the window, an error in the band only with latency jitter.
                scale = float((host[-1] - host[0]) / (dev[-1] - dev[0]))
                dev0 = dev[0]
                for _ in range(6):
                    residual = host - scale * (dev - dev0)
                    band = residual <= np.quantile(residual, 0.1)
                    if band.sum() < 2 or np.ptp(dev[band]) == 0:
                        break
                    scale = float(np.polyfit(dev[band] - dev0, host[band], 1)[0])
                self.scale = scale
                steps = np.diff(dev)
                self.period_ns = float(steps[steps > 0].min()) * self.scale  # consecutive frames: one sample period
            self._offset = float(np.min(host - self.scale * dev)) if dev.size else 0.0
        return self._offset

    def sampled_ns(self, device_us: int) -> float:
        """Host time (ns) at which a frame with this device time was sampled (lower-envelope estimate)."""
        return self.scale * device_us + self._fit()


def frames_after(
    skin: Skin, clock: FrameClock, after_ns: int, n: int, timeout_s: float = 2.0, margin_s: float = 0.002
) -> list[SkinFrame]:
    """The next ``n`` frames sampled after host time ``after_ns`` (plus two sample periods and ``margin_s``)."""
    kept: list[SkinFrame] = []
    silences = 0
    while len(kept) < n:
        try:
            frame = skin.wait_frames(1, timeout=timeout_s)[0]
        except DeviceTimeout:
            # One silence is survivable (the driver reconnects); frames from before it are not fresh anyway.
            silences += 1
            if silences > 1:
                raise
            continue
        clock.observe(frame.device_time_us, frame.host_time_ns)
        if clock.sampled_ns(frame.device_time_us) > after_ns + 2 * clock.period_ns + margin_s * 1e9:
            kept.append(frame)
    return kept


class SkinForceReader:
    """Mean calibrated module forces ``(36, 3)`` N over fresh frames of a connected skin.

    Parameters
    ----------
    skin
        A connected skin with a force calibration set (its frames carry forces).
    n_frames
        Frames averaged per reading.
    """

    def __init__(self, skin: Skin, n_frames: int = 8, timeout_s: float = 2.0, warmup_frames: int = 50) -> None:
        self.skin = skin
        self.n_frames = n_frames
        self.timeout_s = timeout_s
        self.clock = FrameClock()
        for frame in skin.wait_frames(warmup_frames, timeout=timeout_s + warmup_frames * 0.05):
            self.clock.observe(frame.device_time_us, frame.host_time_ns)

    def __call__(self) -> np.ndarray:
        frames = frames_after(self.skin, self.clock, time.monotonic_ns(), self.n_frames, self.timeout_s)
        forces = [f.forces for f in frames]
        if any(f is None for f in forces):
            raise NotCalibratedError("skin frames carry no forces: set a force calibration on the skin first")
        return np.mean(np.stack(forces), axis=0)  # type: ignore[arg-type]
