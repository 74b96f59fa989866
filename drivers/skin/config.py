"""Skin configurations, one registered subclass per backend, and the ``make_skin`` factory.

Each backend has its configuration class, registered under its type name
(:func:`register_skin_config`, :mod:`drivers.registry`): :class:`SerialSkinConfig` (``"serial"``),
:class:`CanSkinConfig` (``"can"``) and :class:`ReplaySkinConfig` (``"replay"``). ``SkinConfig(type=NAME, **fields)``
builds the one registered under ``NAME`` (``"serial"`` when not given), so a configuration read from
a file or a command line stays one call; a field the backend does not have is a
:class:`~drivers.errors.ConfigError`. Configurations are plain data: what a backend needs beside
them (a replay's source of chunks, its clock) are typed arguments of :func:`make_skin` and of the
backend's constructor. Backends are imported on first use (``SkinConfig.backends``), so that e.g.
python-can loads only for CAN skins.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING, Any, ClassVar, Literal

from drivers.errors import ConfigError
from drivers.registry import RegisteredConfig, build, register_config
from drivers.skin.frames import DEFAULT_BAUDRATE, DEFAULT_CAN_BITRATE

if TYPE_CHECKING:
    from drivers.skin.replay import Clock
    from drivers.skin.stream import StreamingSkin

StreamContentName = Literal["counts", "forces", "counts+forces"]


@dataclass(frozen=True)
class SkinConfig(metaclass=RegisteredConfig, family="skin", default_type="serial"):
    """What every skin backend is configured with. Times in seconds.

    ``timeout``: link supervision (silence before an error, command answers) for a live skin.
    """

    type: ClassVar[str] = ""
    timeout: float = 0.5

    def __post_init__(self) -> None:
        for name in _POSITIVE:
            if hasattr(self, name) and not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")


_POSITIVE = ("timeout", "backoff_initial", "backoff_max", "speed")


@dataclass(frozen=True)
class LiveSkinConfig(SkinConfig):
    """What a skin on a live link (serial or CAN) is configured with besides its link. Rates in hertz."""

    rate_hz: int | None = None  # None: the device's default (200 Hz serial, 100 Hz CAN)
    content: StreamContentName = "counts"
    handshake: bool = True  # connect() waits for the device to acknowledge start/rate commands
    backoff_initial: float = 0.05
    backoff_max: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.rate_hz is not None and not 1 <= self.rate_hz <= 2000:
            raise ConfigError(f"rate_hz must be in 1..2000 Hz, got {self.rate_hz}")
        if self.content not in ("counts", "forces", "counts+forces"):
            raise ConfigError(f"content must be counts, forces or counts+forces, got {self.content!r}")


#: ``@register_skin_config(NAME, "module:attribute")``: register a skin configuration class under the type ``NAME``
#: and the backend it builds (:func:`drivers.registry.register_config`)
register_skin_config = partial(register_config, SkinConfig)


@register_skin_config("serial", "drivers.skin.serial_skin:SerialSkin")
@dataclass(frozen=True)
class SerialSkinConfig(LiveSkinConfig):
    """A skin on a serial link: ``url`` a tty path, ``socket://host:port``, ``loop://``,
    ``hwgrep://VID:PID``, ``rfc2217://host:port``, ``spy://PORT?file=trace.txt``; ``baudrate`` in baud."""

    url: str | None = None
    baudrate: int = DEFAULT_BAUDRATE

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (isinstance(self.baudrate, int) and self.baudrate > 0):
            raise ConfigError(f"baudrate must be a positive integer (baud), got {self.baudrate!r}")


@register_skin_config("can", "drivers.skin.can_skin:CanSkin")
@dataclass(frozen=True)
class CanSkinConfig(LiveSkinConfig):
    """A skin on a CAN bus: python-can ``interface``/``channel``/``bitrate`` in bit/s; ``data_bitrate``
    opens the bus as CAN FD with that data-phase rate; ``can_context`` names a section of python-can's
    configuration files and ``CAN_*_<CONTEXT>`` variables that fills in what is not given here (see
    :mod:`drivers.skin.can_skin`)."""

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = DEFAULT_CAN_BITRATE  # None: python-can's configuration (the context's), else the interface's
    data_bitrate: int | None = None  # CAN FD data phase, bit/s; None: classic CAN
    can_context: str | None = None  # python-can configuration context (can.Bus(context=...))

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("bitrate", "data_bitrate"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int) and value > 0):
                raise ConfigError(f"{name} must be a positive integer (bit/s), got {value!r}")
        if self.data_bitrate is not None and self.bitrate is not None and self.data_bitrate < self.bitrate:
            raise ConfigError(f"data_bitrate {self.data_bitrate} bit/s is below the arbitration bitrate {self.bitrate} bit/s")


@register_skin_config("replay", "drivers.skin.replay:make_replay_skin")
@dataclass(frozen=True)
class ReplaySkinConfig(SkinConfig):
    """A recorded raw stream played back: a recording at ``path`` (``.vtskin`` raw serial, or a python-can
    log such as ``.log``/``.blf``/``.asc``), or the source of chunks given to :func:`make_skin`, whose
    ``transport`` (``"serial"`` or ``"can"``) is given here (``None``: the path's suffix decides)."""

    path: str | None = None
    pace: bool = False  # replay at the recorded pace instead of as fast as possible
    speed: float = 1.0  # pace multiplier
    transport: Literal["serial", "can"] | None = None


def make_skin(
    config: SkinConfig,
    *,
    source: Iterable[tuple[int, Any]] | None = None,
    clock: Clock | None = None,
) -> StreamingSkin:
    """Build (not connect) the skin ``config`` describes.

    Parameters
    ----------
    source
        Replay only: ``(host_time_ns, raw chunk)`` pairs instead of ``config.path``
        (e.g. read back from a session file).
    clock
        Replay only: the clock pacing uses (``monotonic_ns()``, ``sleep(s)``).
    """
    resources = {k: v for k, v in (("source", source), ("clock", clock)) if v is not None}
    if resources and not isinstance(config, ReplaySkinConfig):
        raise ConfigError(f"{', '.join(resources)}: for replay skins; this one is {config.type}")
    return build(SkinConfig, config, **resources)  # type: ignore[no-any-return]
