"""The camera's interface (the base of its backends) and the frame type every camera backend returns.

A camera delivers depth as a point cloud in its own optical frame (x right, y
down, z forward along the optical axis, metres), optionally with the depth image
it came from and the camera pose in the robot base frame when the backend knows it.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from drivers.device import Device


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics (pixels). Defaults: Asus Xtion Pro Live / Kinect v1 depth stream."""

    width: int = 640
    height: int = 480
    fx: float = 570.3
    fy: float = 570.3
    cx: float = 319.5
    cy: float = 239.5

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def pixel_rays(self) -> np.ndarray:
        """Unnormalised ray directions ``(H, W, 3)`` in the camera frame, z = 1, for every pixel centre."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        return np.dstack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)])


@dataclass(frozen=True)
class CameraFrame:
    """One capture."""

    sequence: int
    host_time_ns: int  # time.monotonic_ns() when the frame was produced or read
    points: np.ndarray  # (N, 3) float64, metres, camera frame, finite points only
    depth: np.ndarray | None = None  # (H, W) float32 metres along the optical axis, NaN where invalid
    T_base_camera: np.ndarray | None = None  # (4, 4) when known (simulation, a calibrated rig)
    source: str = ""

    def points_in_base(self) -> np.ndarray:
        if self.T_base_camera is None:
            raise ValueError("frame has no camera pose")
        return self.points @ self.T_base_camera[:3, :3].T + self.T_base_camera[:3, 3]


@lru_cache(maxsize=8)
def _cached_pixel_rays(intrinsics: Intrinsics) -> np.ndarray:
    rays = intrinsics.pixel_rays()
    rays.setflags(write=False)
    return rays


def depth_to_points(depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Back-project a depth image (metres along z, NaN invalid) to ``(N, 3)`` camera-frame points."""
    valid = np.isfinite(depth)
    return _cached_pixel_rays(intrinsics)[valid] * depth[valid][:, None].astype(np.float64)


class CameraBase(Device):
    """A depth camera, live, simulated or read from files, and the base of its backends.

    :class:`~drivers.device.Device` holds the lifecycle; a backend implements ``capture``.
    """

    intrinsics: Intrinsics

    @abc.abstractmethod
    def capture(self) -> CameraFrame:
        """Take (or read) the next frame."""


#: The camera interface the exploration and the calibrations type against: every backend is a :class:`CameraBase`.
Camera = CameraBase
