"""The devices a session drives, bundled, and how to build them from a configuration.

:class:`Devices` holds a connected arm and skin (any backend: live, simulated or
replayed) and what the session records about them. :func:`make_devices` builds
them from the ``skin``/``arm`` strings of a :class:`~exploration.config.SessionConfig`
(``serial:URL``, ``can:INTERFACE:CHANNEL``, ``fri:HOST:PORT``), or over a :class:`Cell`:
what a cell hands a host (a simulated one, :class:`drivers.sim.cell.SimulatedCell`, which
the commands start for ``sim``): device configurations, an arm object, a camera and its
mounting. Nothing here knows whether the devices are simulated.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from calibration.skin_forces import CalibratedSkin
from drivers.arm.base import Arm, SkinMeasure
from drivers.arm.config import ArmConfig, make_arm
from drivers.closing import close_all
from drivers.skin.base import ForceCalibration, RawListener, Skin
from drivers.skin.config import SkinConfig, make_skin
from exploration.config import SessionConfig
from exploration.errors import ConfigError


class Cell(Protocol):
    """What a cell hands a host (:class:`drivers.sim.cell.SimulatedCell` is one)."""

    @property
    def name(self) -> str: ...  # the identity cell calibration files carry

    @property
    def skin_config(self) -> SkinConfig: ...

    @property
    def skin_calibration(self) -> ForceCalibration | None: ...  # a force model the host converts CAN counts with

    @property
    def arm(self) -> Arm | None: ...  # an arm object (not connected), or None to build one from arm_config

    @property
    def arm_config(self) -> ArmConfig | None: ...

    @property
    def camera(self) -> Any: ...

    @property
    def T_base_camera(self) -> np.ndarray | None: ...  # the camera's mounting as the cell's drawings give it

    @property
    def description(self) -> dict[str, Any]: ...

    @property
    def skin_clock_scale(self) -> float: ...

    def sim_time(self) -> float: ...

    def close(self) -> None: ...


@dataclass
class Devices:
    """Connected devices of one session.

    Attributes
    ----------
    arm
        The arm, connected.
    skin
        The skin's driver, connected, read through the one owner of its forces
        (:class:`~calibration.skin_forces.CalibratedSkin`: a session's calibration once it has one, a
        force model the skin ships with, or the device's own forces).
    skin_transport : str
        ``"serial"`` or ``"can"``: how raw chunks are recorded.
    press_measure : callable or None
        Module forces ``(36, 3)`` N for the press's skin stop conditions; ``None``: the skin's latest
        frame (refused once older than the frame timeout). The simulated arm without pacing ignores it
        and evaluates its own pad model, since it outruns the skin stream's wall-clock rate.
    camera : Camera or None
        The cell's fixed depth camera, which plans the grid when no box or visual cloud is given.
    T_base_camera : (4, 4) array or None
        The camera's pose in the base frame as the cell knows it (its mounting, or a calibration), metres.
    cell : str
        The cell's name, which a cell calibration file must carry: ``sim`` for the simulated cell, the
        arm's specification (``fri:HOST:PORT``) for a real one.
    description : dict
        What the session file records about the devices (types, world set-up).
    sim_time : callable or None
        The simulated arm's clock (seconds), to report the session's real-time duration.
    skin_clock_scale : float
        Seconds of the skin's device clock per host second: 1 for hardware; more for a
        simulated skin running time-compressed (unpaced), so frames are dated right.
    """

    arm: Arm
    skin: CalibratedSkin
    skin_transport: str = "serial"
    press_measure: SkinMeasure | None = None
    camera: Any = None
    T_base_camera: np.ndarray | None = None
    cell: str = "sim"
    description: dict[str, Any] = field(default_factory=dict)
    sim_time: Callable[[], float] | None = None
    skin_clock_scale: float = 1.0
    _closers: list[Callable[[], None]] = field(default_factory=list)

    def connect_skin(self, driver: Skin, factory: ForceCalibration | None = None) -> None:
        """Connect ``driver`` and read it through ``factory`` (a force model it ships with) until a calibration is used."""
        driver.connect()
        self._closers.insert(0, driver.close)
        self.skin = CalibratedSkin(driver, factory=factory)

    def add_raw_listener(self, callback: RawListener) -> None:
        """Receive every raw chunk of the skin's transport (the recording hook)."""
        self.skin.add_raw_listener(callback)

    def remove_raw_listener(self, callback: RawListener) -> None:
        self.skin.remove_raw_listener(callback)

    def close(self) -> None:
        """Close the skin, then the arm, then whatever the devices were built on; idempotent."""
        closers, self._closers = self._closers, []
        close_all(closers)

    def __enter__(self) -> Devices:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def parse_skin(spec: str) -> dict[str, Any]:
    """``sim`` (a simulated cell's), ``serial:URL`` or ``can:INTERFACE:CHANNEL`` as SkinConfig keyword arguments."""
    kind, _, rest = spec.partition(":")
    if kind == "sim" and not rest:
        return {"type": "sim"}
    if kind == "serial" and rest:
        return {"type": "serial", "url": rest}
    if kind == "can":
        if not rest:  # everything from python-can's configuration (link.can_context)
            return {"type": "can"}
        interface, _, channel = rest.partition(":")
        if interface and channel:
            return {"type": "can", "interface": interface, "channel": channel}
    raise ConfigError(f"skin {spec!r}: expected sim, serial:URL, can:INTERFACE:CHANNEL or can (with link.can_context)")


_SERIAL_LINK = {"baudrate"}
_CAN_LINK = {"bitrate", "data_bitrate", "can_context"}


def link_options(config: SessionConfig, transport: str) -> dict[str, Any]:
    """The ``[link]`` settings as SkinConfig fields, refused where they do not apply (``serial`` or ``can``)."""
    options = config.link.skin_options()
    wrong = sorted(set(options) - (_SERIAL_LINK if transport == "serial" else _CAN_LINK))
    if wrong:
        other = "CAN" if transport == "serial" else "serial"
        names = ", ".join(f"link.{name} (--{name.replace('_', '-')})" for name in wrong)
        raise ConfigError(f"{names}: for {other} skins; this skin is on {transport}")
    if transport == "can" and config.skin == "can" and "can_context" not in options:
        raise ConfigError("skin 'can' without an interface and channel needs link.can_context (--can-context)")
    if "can_context" in options and "bitrate" not in options:
        options["bitrate"] = None  # the context's bit rate (the driver's 1 Mbit/s if it has none)
    return options


def parse_arm(spec: str) -> dict[str, Any]:
    """``sim`` or ``fri:HOST:PORT`` as ArmConfig keyword arguments.

    For FRI, HOST:PORT is the local address the remote computer listens on for the KRC's packets.
    """
    kind, _, rest = spec.partition(":")
    if kind == "sim" and not rest:
        return {"type": "sim"}
    if kind == "fri":
        host, _, port = rest.rpartition(":")
        if host and port.isdigit():
            return {"type": "fri", "fri_host": host, "fri_port": int(port)}
    raise ConfigError(f"arm {spec!r}: expected sim or fri:HOST:PORT")


def cell_devices(cell: Cell) -> Devices:
    """Connect the host's drivers to what ``cell`` hands over; the devices own the cell (closed last)."""
    description = {k: dict(v) if isinstance(v, dict) else v for k, v in cell.description.items()}
    devices = Devices(
        arm=None, skin=None, cell=cell.name, description=description, sim_time=cell.sim_time,  # type: ignore[arg-type]
        skin_clock_scale=cell.skin_clock_scale, camera=cell.camera, T_base_camera=cell.T_base_camera,
    )
    devices._closers.append(cell.close)
    try:
        if cell.arm is not None:
            arm = cell.arm
        elif cell.arm_config is not None:
            arm = make_arm(cell.arm_config)
        else:
            raise ConfigError("the cell hands over neither an arm nor an arm configuration")
        arm.connect()
        devices._closers.insert(0, arm.close)
        devices.arm = arm
        devices.connect_skin(make_skin(cell.skin_config), cell.skin_calibration)
    except BaseException:
        devices.close()
        raise
    devices.skin_transport = cell.skin_config.type
    return devices


def make_devices(config: SessionConfig, cell: Cell | None = None) -> Devices:
    """Build and connect the devices a configuration names, or those ``cell`` hands over.

    ``sim`` names a simulated cell's devices: the command that runs the session starts the cell and
    passes it (``vtac explore`` does, :func:`vtac.app.cell.session_devices`).
    """
    skin_spec, arm_spec = parse_skin(config.skin), parse_arm(config.arm)
    simulated = skin_spec["type"] == "sim", arm_spec["type"] == "sim"
    if any(simulated) and not all(simulated):
        raise ConfigError(
            "a simulated skin needs the simulated arm (its forces come from the arm's contact model) and vice versa"
        )
    if cell is not None:
        return cell_devices(cell)
    if all(simulated):
        raise ConfigError("skin and arm 'sim' are a simulated cell's: start one (drivers.sim.cell.SimulatedCell) and pass it")

    skin_spec.update(link_options(config, skin_spec["type"]))
    arm = make_arm(ArmConfig(**arm_spec))
    devices = Devices(arm=arm, skin=None, cell=config.arm, description={"arm": arm_spec, "skin": skin_spec})  # type: ignore[arg-type]
    try:
        arm.connect()
        devices._closers.append(arm.close)
        devices.connect_skin(make_skin(SkinConfig(**skin_spec)))
    except BaseException:
        devices.close()
        raise
    devices.skin_transport = skin_spec["type"]
    return devices
