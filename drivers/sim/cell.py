"""The simulated cell as one object: a table with objects, the skin device, the arm and the camera.

:class:`SimulatedCell` builds the world, starts the simulated skin on a pseudo-terminal (or a
virtual CAN channel), the simulated arm (in this process, in a child process, or behind the
simulated KRC over loopback UDP) and the cell's depth camera, and hands back what a host is
given on a real cell: device configurations (a serial URL, a CAN channel, an FRI address), an
arm object where the arm runs in process (as python-can's ``VirtualBus`` is a bus), the camera
and its nominal mounting. The drivers read it without knowing it is a simulator, as pyserial's
``loop://`` and python-can's virtual interface are read.

The world's truth (objects, their poses and bounds, the table's height, the camera's true
pose) is reachable here only, through :attr:`SimulatedCell.world` and :attr:`true_T_base_camera`:
for tests and for the scoring of benchmarks. Sessions learn the cell through calibration and what
the sensors report.
"""

from __future__ import annotations

import math
import socket
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from drivers.arm.base import Arm
from drivers.arm.config import ArmConfig, FriArmConfig
from drivers.closing import close_all
from drivers.errors import ConfigError
from drivers.sim.arm import SimArm
from drivers.sim.arm_process import SimArmProcess
from drivers.sim.camera import SimCamera, look_at, perturbed_pose
from drivers.sim.catalog import builtin_object
from drivers.sim.imperfections import Imperfections
from drivers.sim.krc import KrcSim
from drivers.sim.objects import builtin_object_names
from drivers.sim.pads import PadParams
from drivers.sim.skin import SimulatedSkin
from drivers.sim.skin_process import ForceBoard, SkinProcess
from drivers.sim.world import World
from drivers.skin.config import CanSkinConfig, SerialSkinConfig, SkinConfig

# The cell's camera: 0.45 m in front of the exploration area's centre and 0.55 m up (about 0.7 m away,
# 50 degrees of elevation), a fixed RGB-D camera's usual place on a tabletop cell. Metres, base frame.
CELL_CAMERA_EYE = (0.55, -0.45, 0.55)
CELL_CAMERA_TARGET = (0.55, 0.0, 0.0)
CELL_MOUNTING_SEED = 4  # the direction of the camera's mounting error: one mounting, whatever the session's seed

# Unpaced, the skin's clock runs this many times faster than the wall clock. 150 Hz of device time is then
# 600 frames per wall second, which the host's reader decodes in ~20 % of a core; a session waits for the
# frames of every contact measurement, so a faster clock shortens the waits (docs/simulated-cell.md).
UNPACED_SKIN_CLOCK_SCALE = 4.0
SKIN_RATE_HZ = 150  # the skin's sample rate on the cell's link (device time)

ArmRunner = Literal["auto", "inprocess", "process", "fri"]


Pose = tuple[float, float, float]


def resolve_object(name: str | None, pose: Pose | None, seed: int) -> tuple[str, Pose]:
    """Object name and pose on the table (x m, y m, yaw rad): the given ones, else drawn for ``seed``."""
    rng = np.random.default_rng(seed)
    names = builtin_object_names()
    chosen = name if name is not None else names[int(rng.integers(len(names)))]
    if pose is not None:
        return chosen, (float(pose[0]), float(pose[1]), float(pose[2]))
    x = float(rng.uniform(0.50, 0.60))
    y = float(rng.uniform(-0.05, 0.05))
    yaw = float(rng.uniform(-math.pi, math.pi))
    return chosen, (x, y, yaw)


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port nobody listens on now (the FRI remote binds it next)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((host, 0))
        return int(probe.getsockname()[1])


@dataclass(frozen=True)
class CellOptions:
    """What the simulated cell is made of. Lengths in metres, angles as documented.

    Attributes
    ----------
    object_name, pose
        A built-in object and its pose on the table (x m, y m, yaw rad); drawn for ``seed`` when None.
        Ignored when a world is given to the cell.
    seed
        The session's seed: the object's draw, the skin's and the camera's noise, the arm's.
    skin_seed
        Which skin the cell carries (its serial number and optics): one skin for sessions of any seed.
    pacing
        Run the arm and the skin at the wall clock's pace.
    table_height
        The table's top, base z (m).
    skin_transport
        ``"pty"`` (serial over a pseudo-terminal) or ``"can"`` (a virtual CAN channel).
    arm
        ``"inprocess"``, ``"process"`` (a child process runs the 1 kHz loop), ``"fri"`` (the simulated
        KRC on loopback UDP; the host reaches it with the FRI driver) or ``"auto"`` (a child process when
        unpaced on a pty, else in process).
    camera_error
        The camera's true mounting off its nominal one (translation m, rotation degrees), in a direction
        fixed for the cell; the cell reports the nominal pose, which a camera calibration corrects.
    pad_stiffness_scale
        Multiplies the modules' pad stiffness (0.5 a softer skin, 2 a firmer one).
    skin_device
        Extra :class:`~drivers.sim.skin.SimulatedSkin` arguments (``noise_counts``, ``dead_modules``, ...).
    skin_link
        Extra :class:`~drivers.skin.config.SkinConfig` fields for the host's driver (``baudrate``, ``timeout``).
    arm_options
        Extra :class:`~drivers.sim.arm.SimArm` arguments (``pads``, ``true_module_positions``, ...); they
        override what ``imperfections`` gives.
    imperfections
        How far the devices are from their nominal models (:mod:`drivers.sim.imperfections`): the skin's
        true module positions and mounting (drawn from ``skin_seed``: one skin per cell), its on-board
        conversion off its optics, the arm's measured pose and wrench noisy and one cycle late. Perfect by
        default here; sessions of the command line get ``Imperfections.default()`` (``[sim]`` of
        session.toml). Unpaced, the arm stops its presses on the forces the skin will report.
    """

    object_name: str | None = None
    pose: tuple[float, float, float] | None = None
    seed: int = 0
    skin_seed: int = 0
    pacing: bool = False
    table_height: float = 0.0
    skin_transport: Literal["pty", "can"] = "pty"
    arm: ArmRunner = "auto"
    camera_error: tuple[float, float] = (0.0, 0.0)
    pad_stiffness_scale: float = 1.0
    skin_device: dict[str, Any] = field(default_factory=dict)
    skin_link: dict[str, Any] = field(default_factory=dict)
    arm_options: dict[str, Any] = field(default_factory=dict)
    imperfections: Imperfections = field(default_factory=Imperfections.perfect)

    def __post_init__(self) -> None:
        if self.skin_transport not in ("pty", "can"):
            raise ConfigError(f"skin transport {self.skin_transport!r}: pty or can")
        if self.arm not in ("auto", "inprocess", "process", "fri"):
            raise ConfigError(f"arm runner {self.arm!r}: auto, inprocess, process or fri")
        if self.arm == "process" and self.pacing:
            raise ConfigError("a paced simulated arm runs in the host's process")
        if not self.pad_stiffness_scale > 0:
            raise ConfigError(f"pad_stiffness_scale must be positive, got {self.pad_stiffness_scale}")


class SimulatedCell:
    """A running simulated cell (see the module docstring); close it with :meth:`close` or ``with``.

    Attributes a host uses
    ----------------------
    skin_config : SkinConfig
        How the skin driver reaches the skin (``serial`` at a pty path, or ``can`` on a virtual channel).
    skin_calibration
        On CAN, the skin's factory calibration (its ``OptoelectronicModel``), as a vendor ships with a skin: a
        CAN skin streams counts only, and the host converts them with it when forces are asked for; else None.
    arm : Arm or None
        The arm, not yet connected, when it runs in process or in a child process.
    arm_config : ArmConfig or None
        With ``arm="fri"``: the FRI address the host's driver listens on for the simulated KRC.
    camera, T_base_camera
        The cell's depth camera (connected) and its nominal mounting in the base frame.
    name
        The cell's identity in calibration files: ``sim``.
    description
        The set-up a session records (the world's objects, so that a resumed session rebuilds them).
    """

    name = "sim"

    def __init__(self, options: CellOptions | None = None, world: World | None = None) -> None:
        self.options = options = options or CellOptions()
        self.description: dict[str, Any] = {
            "arm": {"type": "sim", "pacing": options.pacing, "runner": options.arm},
            "skin": {"type": "sim", "transport": options.skin_transport},
        }
        self.world = world if world is not None else self._one_object_world(options)
        if world is not None:
            self.description["world"] = {
                "objects": [{"name": o.name, "T_base_object": o.T_base_object.tolist()} for o in world.objects],
                "table_height": world.table_height,
            }
        self._closers: list[Callable[[], None]] = []
        self.arm: Arm | None = None
        self.arm_config: ArmConfig | None = None
        self.skin_device: Any = None
        self.krc: Any = None
        try:
            self._start(options)
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------------------------------ set-up

    def _one_object_world(self, options: CellOptions) -> World:
        name, pose = resolve_object(options.object_name, options.pose, options.seed)
        world = World(table_height=options.table_height)
        world.add(builtin_object(name), pose[:2], pose[2])
        self.description["world"] = {"object": name, "pose": list(pose), "table_height": options.table_height}
        return world

    def _runner(self, options: CellOptions) -> str:
        if options.arm != "auto":
            return options.arm
        return "process" if not options.pacing and options.skin_transport == "pty" else "inprocess"

    def _start(self, options: CellOptions) -> None:
        runner = self._runner(options)
        imperfect = options.imperfections
        arm_options = {**imperfect.arm_options(options.skin_seed), **options.arm_options}
        if imperfect.optics_error and not options.pacing and "stop_forces" not in arm_options:
            # Unpaced, the arm outruns the skin stream and stops on its pad model: on the forces the skin
            # will report for them (its on-board conversion's error included), not on the true ones.
            dead = tuple(options.skin_device.get("dead_modules", ()))
            arm_options["stop_forces"] = imperfect.stop_forces(options.skin_seed, dead)
            # ... and sees them once per skin sample, as a controller reading the stream does.
            arm_options.setdefault("stop_period_s", 1.0 / float(options.skin_link.get("rate_hz", SKIN_RATE_HZ)))
        if options.pad_stiffness_scale != 1.0 and "pads" not in arm_options:
            base = PadParams()
            arm_options["pads"] = PadParams(
                hertz_stiffness=base.hertz_stiffness * options.pad_stiffness_scale,
                backing_stiffness=base.backing_stiffness * options.pad_stiffness_scale,
            )
        self.sim_arm = SimArm(self.world, seed=options.seed, pacing=options.pacing, **arm_options)
        # Unpaced on a pty, the skin device runs in a process of its own, and with it the arm's 1 kHz loop (as
        # a real arm's runs on its controller): in one interpreter the skin's threads take its lock from the
        # physics at every frame. No device keeps to the wall clock then: the arm runs as fast as it
        # computes, the skin's clock UNPACED_SKIN_CLOCK_SCALE times faster than real time. Not on virtual
        # CAN: its device and bus share the host's interpreter with the arm, and twice the frames made a
        # session twice as slow.
        separate = not options.pacing and options.skin_transport == "pty" and runner != "fri"
        clock_scale = UNPACED_SKIN_CLOCK_SCALE if separate else 1.0
        self.skin_clock_scale = float(options.skin_device.get("clock_scale", clock_scale))
        self.description["skin"]["clock_scale"] = self.skin_clock_scale
        self._start_skin(options, separate)
        if runner == "process":
            # The child must not need open3d (its thread pools do not survive a fork): the pads read the
            # world's height raster, built here before forking.
            self.world.raster()
            self.arm = SimArmProcess(self.sim_arm)
            self.sim_time: Callable[[], float] = self._process_time
        elif runner == "fri":
            self._start_krc()
            self.sim_time = lambda: float(self.sim_arm.time_s)
        else:
            self.arm = self.sim_arm
            self.sim_time = lambda: float(self.sim_arm.time_s)
        self._start_camera(options)

    def _process_time(self) -> float:
        assert self.arm is not None
        return float(self.arm.state().time_s)

    def _start_skin(self, options: CellOptions, separate: bool) -> None:
        # Counts and the device's own forces: points need forces without a calibration file, a later
        # --calibration needs the counts. The pair fits a 1 Mbaud link up to ~190 Hz.
        link: dict[str, Any] = {"content": "counts+forces", "rate_hz": SKIN_RATE_HZ, "timeout": 2.0}
        link.update(options.skin_link)
        device: dict[str, Any] = {
            **options.imperfections.skin_options(),
            "seed": options.skin_seed,
            "noise_seed": options.seed,
            "clock_scale": self.skin_clock_scale,
            "baudrate": int(link.get("baudrate") or 1_000_000),
        }
        if link.get("bitrate"):
            device["can_bitrate"] = int(link["bitrate"])
        device.update({k: v for k, v in options.skin_device.items() if k != "clock_scale"})
        device["clock_scale"] = self.skin_clock_scale
        if separate:
            board = ForceBoard()
            self._closers.extend([lambda: self.sim_arm.publish_forces_to(None), board.close])
            self.sim_arm.publish_forces_to(board)
            self.skin_device = SkinProcess(board, **device)
            self._closers.insert(0, self.skin_device.close)
            url = self.skin_device.start_pty()
        else:
            self.skin_device = SimulatedSkin(self.sim_arm.module_forces, **device)
            self._closers.insert(0, self.skin_device.close)
        self.skin_calibration = None
        if options.skin_transport == "pty":
            if not separate:
                url = self.skin_device.start_pty()
            self.skin_config: SkinConfig = SerialSkinConfig(url=url, **link)
        else:
            channel = f"vtac-sim-cell-{id(self):x}"
            self.skin_device.start_can(channel, "virtual")
            # CAN carries counts only: forces asked for come from the skin's factory calibration on the host.
            if link["content"] != "counts":
                self.skin_calibration = self.skin_device.factory_calibration
            link["content"] = "counts"
            self.skin_config = CanSkinConfig(interface="virtual", channel=channel, **link)

    def _start_krc(self) -> None:
        self.sim_arm.connect()
        self._closers.append(self.sim_arm.close)
        port = free_udp_port()
        self.krc = KrcSim(self.sim_arm, ("127.0.0.1", port), lockstep=not self.options.pacing)
        self.krc.start()
        self._closers.insert(0, self.krc.stop)
        self.arm_config = FriArmConfig(fri_host="127.0.0.1", fri_port=port, connect_timeout=10.0, link_timeout=5.0)
        self.description["arm"]["fri"] = f"127.0.0.1:{port}"

    def _start_camera(self, options: CellOptions) -> None:
        self.camera = SimCamera(self.world, seed=options.seed)
        self.T_base_camera = look_at(np.asarray(CELL_CAMERA_EYE), np.asarray(CELL_CAMERA_TARGET))
        self.true_T_base_camera = (
            perturbed_pose(self.T_base_camera, *options.camera_error, seed=CELL_MOUNTING_SEED)
            if any(options.camera_error) else self.T_base_camera
        )
        self.camera.set_pose(self.true_T_base_camera)
        self.camera.connect()
        self._closers.append(self.camera.close)

    # ---------------------------------------------------------------------------------------- lifecycle

    def close(self) -> None:
        """Stop the KRC, the skin device and whatever else the cell started; idempotent."""
        closers, self._closers = self._closers, []
        close_all(closers)

    def __enter__(self) -> SimulatedCell:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

