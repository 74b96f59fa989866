"""The tactile skin: protocol, wire codecs, serial and CAN drivers, recording and replay.

Build one with :func:`make_skin` from its backend's configuration (:class:`SerialSkinConfig`,
:class:`CanSkinConfig`, :class:`ReplaySkinConfig`, or ``SkinConfig(type=...)``, which builds the
one registered under that type); every backend derives from
:class:`~drivers.skin.stream.StreamingSkin` and implements :class:`~drivers.skin.base.Skin`.
The wire protocol is docs/skin-protocol.md.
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
    RawListener,
    Skin,
    SkinCounters,
    SkinFrame,
    SkinIdentity,
    nominal_module_positions,
)
from drivers.skin.config import (
    CanSkinConfig,
    LiveSkinConfig,
    ReplaySkinConfig,
    SerialSkinConfig,
    SkinConfig,
    make_skin,
    register_skin_config,
)

__all__ = [
    "COUNTS_MAX",
    "DEFAULT_T_EE_SKIN",
    "MODULE_PITCH_M",
    "N_CHANNELS",
    "N_COLS",
    "N_MODULES",
    "N_ROWS",
    "SKIN_SIDE_M",
    "CanSkinConfig",
    "ForceCalibration",
    "LiveSkinConfig",
    "RawListener",
    "ReplaySkinConfig",
    "SerialSkinConfig",
    "Skin",
    "SkinConfig",
    "SkinCounters",
    "SkinFrame",
    "SkinIdentity",
    "make_skin",
    "nominal_module_positions",
    "register_skin_config",
]
