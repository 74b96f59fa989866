"""Camera configurations, one registered subclass per backend, and the ``make_camera`` factory.

:class:`FileCameraConfig` (``"files"``: a user's clouds, in order) is registered under its type name
(:func:`register_camera_config`, :mod:`drivers.registry`); ``CameraConfig(type=NAME, **fields)``
builds the one registered under ``NAME`` (``"files"`` when not given). The simulated camera is a
simulated cell's (:mod:`drivers.sim.cell`), not a backend here.
"""

from __future__ import annotations

import builtins
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, TypeVar

from drivers.camera.base import Camera, Intrinsics
from drivers.registry import RegisteredConfig, build, register_config

_C = TypeVar("_C", bound=type)


@dataclass(frozen=True)
class CameraConfig(metaclass=RegisteredConfig):
    """What every camera backend is configured with: its intrinsics."""

    type: ClassVar[str] = ""
    family: ClassVar[str] = "camera"
    default_type: ClassVar[str] = "files"
    configs: ClassVar[dict[str, builtins.type]] = {}  # type name -> configuration class
    backends: ClassVar[dict[str, str]] = {}  # type name -> "module:attribute" building the backend
    intrinsics: Intrinsics = Intrinsics()


def register_camera_config(name: str, backend: str) -> Callable[[_C], _C]:
    """Register a camera configuration class under the type ``name``; ``backend``: the ``"module:attribute"`` it builds."""
    return register_config(CameraConfig, name, backend)


#: type name -> ``"module:attribute"`` building the backend, imported on first use
CAMERA_REGISTRY: dict[str, str] = CameraConfig.backends


@register_camera_config("files", "drivers.camera.files:make_file_camera")
@dataclass(frozen=True)
class FileCameraConfig(CameraConfig):
    """A directory of ``.pcd``/``.ply``/``.xyz``/``.npy`` clouds, or one file, read in order."""

    path: str | None = None
    loop: bool = False  # start again after the last file


def make_camera(config: CameraConfig) -> Camera:
    """Build (not connect) the camera backend ``config`` describes."""
    return build(CameraConfig, config)  # type: ignore[no-any-return]
