"""The devices a session drives, bundled, and how to build them from a configuration.

:class:`Devices` holds a connected arm and skin (any backend: live, simulated or
replayed) and what the session records about them. :func:`make_devices` builds
them from the ``skin``/``arm`` strings of a :class:`~exploration.config.SessionConfig`
(``sim``, ``serial:URL``, ``can:INTERFACE:CHANNEL``, ``fri:HOST:PORT``);
:func:`simulated_devices` builds the embedded default: a simulated table with one
object, the simulated arm in process, and the simulated skin speaking the wire
protocol over a pseudo-terminal, read by the real serial driver.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.arm.base import Arm, SkinMeasure
from drivers.skin.base import Skin
from exploration.config import ObjectConfig, SessionConfig
from exploration.errors import ConfigError, ExplorationError

RawListener = Callable[[int, Any], None]


# The simulated cell's camera: 0.45 m in front of the exploration area's centre and 0.55 m up (about 0.7 m
# away, 50 degrees of elevation), a fixed RGB-D camera's usual place on a tabletop cell. Metres, base frame.
CELL_CAMERA_EYE = (0.55, -0.45, 0.55)
CELL_MOUNTING_SEED = 4  # the direction of the simulated camera's mounting error, the same in every session
CELL_CAMERA_TARGET = (0.55, 0.0, 0.0)
log = logging.getLogger(__name__)

# Unpaced simulated sessions: the simulated skin's clock runs this many times faster than the wall clock.
# 150 Hz of device time is then 300 frames per wall second, which the host's reader decodes in ~10 % of a core.
UNPACED_SKIN_CLOCK_SCALE = 2.0


@dataclass
class Devices:
    """Connected devices of one session.

    Attributes
    ----------
    arm, skin
        The devices, connected.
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
    skin: Skin
    skin_transport: str = "serial"
    press_measure: SkinMeasure | None = None
    camera: Any = None
    T_base_camera: np.ndarray | None = None
    cell: str = "sim"
    description: dict[str, Any] = field(default_factory=dict)
    sim_time: Callable[[], float] | None = None
    skin_clock_scale: float = 1.0
    world: Any = None  # the simulated world, when simulated
    _closers: list[Callable[[], None]] = field(default_factory=list)

    def add_raw_listener(self, callback: RawListener) -> None:
        """Receive every raw chunk of the skin's transport (the recording hook)."""
        add = getattr(self.skin, "add_raw_listener", None)
        if add is None:
            raise ExplorationError(f"{type(self.skin).__name__} has no raw-chunk hook: its stream cannot be recorded")
        add(callback)

    def remove_raw_listener(self, callback: RawListener) -> None:
        remove = getattr(self.skin, "remove_raw_listener", None)
        if remove is not None:
            remove(callback)

    def close(self) -> None:
        """Close the skin, then the arm, then whatever the devices were built on; idempotent."""
        closers, self._closers = self._closers, []
        for close in closers:
            try:
                close()
            except Exception:  # closing the rest matters more than one failing close; say which failed
                log.exception("closing %s failed", getattr(close, "__qualname__", close))

    def __enter__(self) -> Devices:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def resolve_object(config: SessionConfig) -> ObjectConfig:
    """Object name and pose for the simulated table: the configured ones, else random for the seed.

    The result is what the session records, so a resumed session puts the same object in the same place.
    """
    from drivers.sim.objects import builtin_object_names

    rng = np.random.default_rng(config.seed)
    names = builtin_object_names()
    name = config.object.name if config.object.name is not None else names[int(rng.integers(len(names)))]
    if config.object.pose is not None:
        return ObjectConfig(name=name, pose=config.object.pose)
    x = float(rng.uniform(0.50, 0.60))
    y = float(rng.uniform(-0.05, 0.05))
    yaw = float(rng.uniform(-math.pi, math.pi))
    return ObjectConfig(name=name, pose=(x, y, yaw))


def parse_skin(spec: str) -> dict[str, Any]:
    """``sim``, ``serial:URL`` or ``can:INTERFACE:CHANNEL`` as SkinConfig keyword arguments."""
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


def simulated_devices(
    object_name: str | None = None,
    pose: tuple[float, float, float] | None = None,
    seed: int = 0,
    pacing: bool = False,
    table_height: float = 0.0,
    skin_transport: str = "pty",
    skin_options: dict[str, Any] | None = None,
    arm_options: dict[str, Any] | None = None,
    world: Any = None,
    arm_process: bool | None = None,
    camera_error: tuple[float, float] = (0.0, 0.0),
    skin_seed: int = 0,
) -> Devices:
    """The embedded default devices: a simulated world, arm and skin (through the real skin driver).

    Parameters
    ----------
    object_name, pose
        Built-in object and its pose on the table (x m, y m, yaw rad); random for the seed when None.
        Ignored when ``world`` is given.
    seed
        Seeds the object pose, the skin's noise and the arm.
    skin_seed
        Which simulated skin the cell carries (its serial number and optics): one skin for sessions of any
        seed, so that its calibrations and the cell's apply to all of them.
    pacing
        Run the simulated arm at real-time pace.
    skin_transport
        ``"pty"`` (serial driver over a pseudo-terminal) or ``"can"`` (CAN driver on a virtual bus).
    skin_options, arm_options
        Extra :class:`~drivers.skin.config.SkinConfig` / ``ArmConfig`` fields.
    world
        A ready :class:`~drivers.sim.world.World` (e.g. with extra obstacles) instead of one object.
    arm_process
        Run the simulated arm in a child process (:class:`~drivers.sim.arm_process.SimArmProcess`);
        default: when unpaced with the skin device in its own process. The child keeps the world it was
        started with: a procedure that moves objects during the run needs ``arm_process=False``.
    camera_error
        The cell camera's true pose off its nominal one, (translation m, rotation degrees), in a direction
        fixed for the cell (not the session's seed: one mounting); the devices report the nominal pose,
        which a camera calibration corrects.
    """
    from drivers.arm.config import ArmConfig, make_arm  # type: ignore[import-not-found]
    from drivers.sim.world import World
    from drivers.skin.config import SkinConfig, make_skin

    description: dict[str, Any] = {"arm": {"type": "sim", "pacing": pacing}, "skin": {"type": "sim", "transport": skin_transport}}
    if world is None:
        from drivers.sim.objects import builtin_object

        resolved = resolve_object(SessionConfig(seed=seed, object=ObjectConfig(object_name, pose)))
        assert resolved.name is not None and resolved.pose is not None
        world = World(table_height=table_height)
        world.add(builtin_object(resolved.name), resolved.pose[:2], resolved.pose[2])
        description["world"] = {"object": resolved.name, "pose": list(resolved.pose), "table_height": table_height}
    else:
        description["world"] = {
            "objects": [{"name": o.name, "T_base_object": o.T_base_object.tolist()} for o in world.objects],
            "table_height": world.table_height,
        }
    # Counts and the device's own forces: points need forces without a calibration file, a later
    # --calibration needs the counts. The pair fits a 1 Mbaud link up to ~190 Hz.
    # A generous link timeout: the simulation shares the machine with the arm's physics, and a busy host
    # must not read as a silent device during the connection handshake.
    options: dict[str, Any] = {
        "content": "counts+forces", "rate_hz": 150, "sim_seed": skin_seed, "sim_noise_seed": seed, "timeout": 2.0
    }
    if not pacing and skin_transport == "pty":
        # Faster than real time, the skin device runs in a process of its own, and so does the arm's 1 kHz
        # loop (as a real arm's runs on its controller): in one interpreter the skin's threads take its lock
        # from the physics at every frame (drivers.sim.skin_process, drivers.sim.arm_process).
        # And no device keeps to the wall clock: the arm runs as fast as it computes, the skin's clock
        # UNPACED_SKIN_CLOCK_SCALE times faster than real time (its frames keep their device-time spacing).
        # A session waits for skin frames at every vertex; the host decodes this rate with room to spare.
        # Not on virtual CAN: its device and bus share the host's interpreter with the arm, and twice the
        # frames made a session twice as slow (holder, 130 vertices: 35 -> 74 s).
        options.update(sim_process=True, sim_clock_scale=UNPACED_SKIN_CLOCK_SCALE)
    options.update(skin_options or {})
    description["skin"]["clock_scale"] = float(options.get("sim_clock_scale", 1.0))
    separate = bool(options.get("sim_process"))
    sim_arm: Any = make_arm(ArmConfig(type="sim", seed=seed, pacing=pacing, **(arm_options or {})), world=world)
    arm: Any = sim_arm
    devices = Devices(arm=arm, skin=None, world=world, description=description)  # type: ignore[arg-type]
    try:
        force_source: Any = sim_arm.module_forces
        if separate:
            from drivers.sim.arm_process import SimArmProcess
            from drivers.sim.skin_process import ForceBoard

            board = ForceBoard()
            devices._closers.extend([lambda: sim_arm.publish_forces_to(None), board.close])
            sim_arm.publish_forces_to(board)
            force_source = board
            if (arm_process if arm_process is not None else not pacing):
                # The child must not need open3d (its thread pools do not survive a fork): the pads read the
                # world's height raster, built here before forking.
                world.raster()
                arm = devices.arm = SimArmProcess(sim_arm)
        arm.connect()
        devices._closers.insert(0, arm.close)
        skin = make_skin(SkinConfig(type="sim", sim_transport=skin_transport, **options), force_source=force_source)  # type: ignore[arg-type]
        skin.connect()
        devices._closers.insert(0, skin.close)
    except BaseException:
        devices.close()
        raise
    devices.skin = skin
    devices.skin_transport = "can" if skin_transport == "can" else "serial"
    devices.sim_time = lambda: float(arm.state().time_s)
    devices.skin_clock_scale = float(options.get("sim_clock_scale", 1.0))
    from drivers.sim.camera import SimCamera, look_at, perturbed_pose

    # The cell's depth camera, fixed in front of the table, looking down at the exploration area: it plans
    # the grid when no box is given, as a real cell's would (the world's own bounds are never read).
    camera = SimCamera(world, seed=seed)
    T_base_camera = look_at(np.asarray(CELL_CAMERA_EYE), np.asarray(CELL_CAMERA_TARGET))
    camera.set_pose(perturbed_pose(T_base_camera, *camera_error, seed=CELL_MOUNTING_SEED) if any(camera_error) else T_base_camera)
    camera.connect()
    devices.camera, devices.T_base_camera = camera, T_base_camera
    devices._closers.append(camera.close)
    return devices


def make_devices(config: SessionConfig) -> Devices:
    """Build and connect the devices a configuration names (``sim`` pieces on the simulated world)."""
    skin_spec, arm_spec = parse_skin(config.skin), parse_arm(config.arm)
    if skin_spec["type"] == "sim" and arm_spec["type"] == "sim":
        obj = resolve_object(config)
        height = config.table.height if config.table.height is not None else 0.0
        arm_options: dict[str, Any] = {}
        if config.sim.pad_stiffness_scale != 1.0:
            from drivers.sim.pads import PadParams

            base = PadParams()
            arm_options["pads"] = PadParams(
                hertz_stiffness=base.hertz_stiffness * config.sim.pad_stiffness_scale,
                backing_stiffness=base.backing_stiffness * config.sim.pad_stiffness_scale,
            )
        return simulated_devices(
            obj.name, obj.pose, seed=config.seed, pacing=config.pacing, table_height=height, arm_options=arm_options,
            camera_error=(config.sim.camera_error_mm * 1e-3, config.sim.camera_error_deg), skin_seed=config.sim.skin_seed,
            skin_options=link_options(config, "serial") or None,  # the simulated skin's link: a pty, serial rules
        )
    if skin_spec["type"] == "sim" or arm_spec["type"] == "sim":
        raise ConfigError(
            "a simulated skin needs the simulated arm (its forces come from the arm's contact model) and vice versa"
        )
    from drivers.arm.config import ArmConfig, make_arm
    from drivers.skin.config import SkinConfig, make_skin

    skin_spec.update(link_options(config, skin_spec["type"]))
    arm = make_arm(ArmConfig(**arm_spec))
    devices = Devices(arm=arm, skin=None, cell=config.arm, description={"arm": arm_spec, "skin": skin_spec})  # type: ignore[arg-type]
    try:
        arm.connect()
        devices._closers.append(arm.close)
        skin = make_skin(SkinConfig(**skin_spec))
        skin.connect()
        devices._closers.insert(0, skin.close)
    except BaseException:
        devices.close()
        raise
    devices.skin = skin
    devices.skin_transport = skin_spec["type"]
    return devices
