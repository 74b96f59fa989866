"""Tactile exploration: grid planning, the press controller, session recording, resume and replay.

The entry points (imported on first use, so ``import exploration.errors`` stays light)::

    exploration.run_session(config, devices, output_dir, progress=...) -> SessionResult
    exploration.replay_session(session, output=None, beta=None, calibration=None) -> SessionResult
    exploration.make_devices(config, cell=None) -> Devices   # from "serial:URL", "fri:HOST:PORT", ..., or a cell's
    exploration.load_config(path) -> SessionConfig

See docs/exploration.md.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "run_session": "exploration.session",
    "replay_session": "exploration.replaying",
    "SessionResult": "exploration.sessiondir",
    "Progress": "exploration.sessiondir",
    "make_devices": "exploration.devices",
    "Devices": "exploration.devices",
    "load_config": "exploration.config",
    "SessionConfig": "exploration.config",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'exploration' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
