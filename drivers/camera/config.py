"""Camera configuration and the ``make_camera`` factory (a dict registry with lazy imports)."""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from drivers.camera.base import Camera, Intrinsics
from drivers.errors import ConfigError


@dataclass(frozen=True)
class CameraConfig:
    """``type``: ``"files"`` (a user's clouds, in order). The simulated camera is a simulated cell's
    (:mod:`drivers.sim.cell`), not a backend here."""

    type: str = "files"
    intrinsics: Intrinsics = Intrinsics()
    path: str | None = None  # "files": a directory of .pcd/.ply/.xyz/.npy clouds or one file
    loop: bool = False  # "files": start again after the last file


CAMERA_REGISTRY: dict[str, str] = {
    "files": "drivers.camera.files:make_file_camera",
}


def make_camera(config: CameraConfig, **resources: Any) -> Camera:
    """Build (not connect) the camera backend named by ``config.type``; ``resources``: live objects it needs."""
    entry = CAMERA_REGISTRY.get(config.type)
    if entry is None:
        raise ConfigError(f"unknown camera type {config.type!r}; known: {', '.join(sorted(CAMERA_REGISTRY))}")
    module_name, function_name = entry.split(":")
    return getattr(importlib.import_module(module_name), function_name)(config, **resources)
