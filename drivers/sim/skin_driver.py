"""A simulated skin device and the host's real driver reading it, started and closed together (tests, benches).

The driver is the one a real skin is read with (:class:`~drivers.skin.serial_skin.SerialSkin` on the device's
pty, :class:`~drivers.skin.can_skin.CanSkin` on its virtual CAN channel); it cannot tell it reads a simulator.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

from drivers.errors import ConfigError
from drivers.sim.skin import SimulatedSkin
from drivers.sim.skin_forces import ForceSource
from drivers.sim.skin_process import SkinProcess
from drivers.skin.config import CanSkinConfig, SerialSkinConfig, SkinConfig, make_skin
from drivers.skin.stream import StreamingSkin


@contextlib.contextmanager
def open_simulated_skin(
    force_source: ForceSource | None = None,
    *,
    transport: str = "pty",
    process: bool = False,
    link: dict[str, Any] | None = None,
    **device_options: Any,
) -> Iterator[tuple[StreamingSkin, Any]]:
    """A simulated skin device started on a pty (or a virtual CAN channel), read by the host's real driver.

    Yields ``(skin, device)``: the connected driver (:class:`~drivers.skin.serial_skin.SerialSkin` or
    :class:`~drivers.skin.can_skin.CanSkin`, which know nothing of the simulator) and the device, for
    fault injection and its truth (``device.model``). ``process`` runs the device in a child process
    (:class:`~drivers.sim.skin_process.SkinProcess`; forces from a ``ForceBoard`` or its scripted load).
    ``link``: :class:`~drivers.skin.config.SkinConfig` fields for the driver; ``device_options``:
    :class:`SimulatedSkin` arguments. Both are closed on exit, the driver first. A CAN skin streams counts
    only: read it through :class:`calibration.skin_forces.CalibratedSkin` with ``factory=device.factory_calibration``
    for the forces a host computes from them.
    """
    options = {"timeout": 2.0, **(link or {})}  # generous: the simulation shares a possibly loaded host
    if process:
        if transport != "pty":
            raise ConfigError("a simulated skin in its own process speaks over a pty only")
        device: Any = SkinProcess(force_source, **device_options)  # type: ignore[arg-type]
    else:
        device = SimulatedSkin(force_source, **device_options)
    with contextlib.ExitStack() as stack:
        stack.callback(device.close)
        if transport == "pty":
            config: SkinConfig = SerialSkinConfig(url=device.start_pty(), **options)
        elif transport == "can":
            channel = options.pop("channel", None) or f"vtac-sim-skin-{id(device):x}"
            device.start_can(channel, "virtual")
            config = CanSkinConfig(interface="virtual", channel=channel, **options)
        else:
            raise ConfigError(f"unknown simulated skin transport {transport!r} (pty or can)")
        skin = make_skin(config)
        skin.connect()
        stack.callback(skin.close)
        yield skin, device
