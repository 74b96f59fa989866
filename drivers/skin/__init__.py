"""The tactile skin: protocol, wire codecs, serial and CAN drivers, recording and replay.

Build one with :func:`make_skin` from a :class:`SkinConfig`; every backend implements
:class:`~drivers.skin.base.Skin`. The wire protocol is docs/skin-protocol.md.
"""

from drivers.skin.base import (
    COUNTS_MAX,
    DEFAULT_T_EE_SKIN,
    MODULE_PITCH_M,
    N_CHANNELS,
    N_COLS,
    N_MODULES,
    N_ROWS,
    SKIN_SIDE_M,
    ForceCalibration,
    Skin,
    SkinCounters,
    SkinFrame,
    SkinIdentity,
    nominal_module_positions,
)
from drivers.skin.config import SKIN_REGISTRY, SkinConfig, make_skin

__all__ = [
    "COUNTS_MAX",
    "DEFAULT_T_EE_SKIN",
    "MODULE_PITCH_M",
    "N_CHANNELS",
    "N_COLS",
    "N_MODULES",
    "N_ROWS",
    "SKIN_REGISTRY",
    "SKIN_SIDE_M",
    "ForceCalibration",
    "Skin",
    "SkinConfig",
    "SkinCounters",
    "SkinFrame",
    "SkinIdentity",
    "make_skin",
    "nominal_module_positions",
]
