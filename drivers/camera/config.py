"""Camera configurations, one registered subclass per backend, and the ``make_camera`` factory.

:class:`FileCameraConfig` (``"files"``: a user's clouds, in order) is registered under its type name
(:func:`register_camera_config`, :mod:`drivers.registry`); ``CameraConfig(type=NAME, **fields)``
builds the one registered under ``NAME`` (``"files"`` when not given). The simulated camera is a
simulated cell's (:mod:`drivers.sim.cell`), not a backend here.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import ClassVar

from drivers.camera.base import Camera, Intrinsics
from drivers.registry import RegisteredConfig, build, register_config


@dataclass(frozen=True)
class CameraConfig(metaclass=RegisteredConfig, family="camera", default_type="files"):
    """What every camera backend is configured with: its intrinsics."""

    type: ClassVar[str] = ""
    intrinsics: Intrinsics = Intrinsics()


#: ``@register_camera_config(NAME, "module:attribute")``: register a camera configuration class under the type ``NAME``
#: and the backend it builds (:func:`drivers.registry.register_config`)
register_camera_config = partial(register_config, CameraConfig)


@register_camera_config("files", "drivers.camera.files:make_file_camera")
@dataclass(frozen=True)
class FileCameraConfig(CameraConfig):
    """A directory of ``.pcd``/``.ply``/``.xyz``/``.npy`` clouds, or one file, read in order."""

    path: str | None = None
    loop: bool = False  # start again after the last file


def make_camera(config: CameraConfig) -> Camera:
    """Build (not connect) the camera backend ``config`` describes."""
    return build(CameraConfig, config)  # type: ignore[no-any-return]
