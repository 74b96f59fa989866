"""A camera that replays a user's point-cloud files (what a real handheld capture left on disk).

Each :meth:`FileCamera.capture` returns the next file's points as a frame in the
camera frame (the files are taken to be in the camera's own frame, as a user's
camera delivers them); the pose is unknown. Reads ``.pcd`` and ``.ply`` through
open3d, ``.xyz``/``.txt`` as text and ``.npy`` as arrays; non-finite points are dropped.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from drivers.camera.base import CameraBase, CameraFrame, Intrinsics
from drivers.camera.config import FileCameraConfig
from drivers.errors import ConfigError, DeviceNotConnected, DeviceTimeout

CLOUD_SUFFIXES = (".pcd", ".ply", ".xyz", ".txt", ".npy")


def read_points(path: Path) -> np.ndarray:
    suffix = path.suffix.lower()
    if suffix == ".npy":
        points = np.load(path, allow_pickle=False)
    elif suffix in (".xyz", ".txt"):
        points = np.loadtxt(path, comments="#", ndmin=2)[:, :3]
    else:
        import open3d as o3d

        points = np.asarray(o3d.io.read_point_cloud(path).points)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return points[np.isfinite(points).all(axis=1)]


class FileCamera(CameraBase):
    """Replays clouds from a directory (sorted by name) or a single file; implements the Camera protocol."""

    def __init__(self, path: str | Path, intrinsics: Intrinsics | None = None, loop: bool = False) -> None:
        self.path = Path(path)
        self.intrinsics = intrinsics or Intrinsics()
        self.loop = loop
        self._files: list[Path] = []
        self._next = 0
        self._connected = False

    def connect(self) -> None:
        if self.path.is_dir():
            files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in CLOUD_SUFFIXES and not p.name.startswith("."))
        elif self.path.is_file():
            files = [self.path]
        else:
            raise ConfigError(f"{self.path}: no such file or directory")
        if not files:
            raise ConfigError(f"{self.path}: no cloud files ({', '.join(CLOUD_SUFFIXES)})")
        self._files, self._next, self._connected = files, 0, True

    def close(self) -> None:
        self._connected = False


    def capture(self) -> CameraFrame:
        if not self._connected:
            raise DeviceNotConnected("file camera is not connected")
        if self._next >= len(self._files):
            if not self.loop:
                raise DeviceTimeout(f"{self.path}: no more clouds")
            self._next = 0
        path = self._files[self._next]
        self._next += 1
        return CameraFrame(sequence=self._next, host_time_ns=time.monotonic_ns(), points=read_points(path), source=str(path))


def make_file_camera(config: FileCameraConfig) -> FileCamera:
    if not config.path:
        raise ConfigError("a 'files' camera needs a path")
    return FileCamera(config.path, config.intrinsics, config.loop)
