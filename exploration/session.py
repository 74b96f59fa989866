"""Sessions: run, resume and replay an exploration, and write its outputs.

A session lives in one directory::

    DIR/session.mcap             the recording (see docs/exploration.md for its channels)
    DIR/session.resume-N.mcap    one more file per resumption
    DIR/cloud.pcd                the tactile cloud, table removed (float32 PCD, as PCL writes it)
    DIR/contacts.npz             every contact: points (float64), forces, modules, vertex ids, table mask

:func:`run_session` explores (or, with ``resume=True``, continues after the last
completed vertex); :func:`replay_session` runs the same controller on replay devices
built from the recording and recomputes the cloud from the raw skin stream.
"""

from __future__ import annotations

import datetime
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.arm.base import TOOL_DOWN
from drivers.errors import DeviceError, SafetyLimitExceeded, SkinError
from drivers.skin.base import DEFAULT_T_EE_SKIN, SkinIdentity
from exploration.armlog import RecordingArm, ReplayArm, limits_from_dict, limits_to_dict
from exploration.config import ObjectConfig, SessionConfig, config_from_dict
from exploration.contacts import Contacts, module_positions_ee
from exploration.controller import Controller, DeviceClock, SafetyAbort
from exploration.devices import Devices
from exploration.errors import ConfigError, ExplorationAborted, ExplorationError, PlanError, SessionFileError, Terminated
from exploration.grid import Box, GridPlan, box_from_cloud, check_workspace, plan_grid
from exploration.recording import (
    FORMAT_VERSION,
    READABLE_FORMATS,
    RECOGNITION,
    VERTEX_DONE,
    SessionDamage,
    SessionLog,
    SessionWriter,
    next_segment_path,
    read_session_file,
    session_segments,
)
from exploration.replay import encode_raw_chunk, session_skin
from exploration.table import TableFit, remove_table
from outputs import atomic_output, check_output, check_output_dir, same_file

FLOOR_BELOW_TABLE = 0.005  # presses may end this far below a known table top (pad compression), metres
#: the reason of the end event of a session the anytime stop rule ended
RECOGNISED = "recognised"


@dataclass(frozen=True)
class Progress:
    """Reported after every vertex (and once, with ``done == first``, before the first)."""

    done: int  # vertices completed so far, this and earlier segments
    total: int
    vertex: int | None  # the vertex just completed
    contacts: int  # contacts of that vertex
    total_contacts: int


ProgressCallback = Callable[[Progress], None]


@dataclass
class SessionResult:
    """What a session (or a replay) produced."""

    vertices: int  # planned
    completed: int
    contacts: int  # all contacts, table included
    points: int  # cloud points (table removed)
    table_points: int
    aborts: int  # aborts recorded in the session, all segments
    duration_s: float  # wall clock of this run
    sim_duration_s: float | None  # simulated arm's clock over this run (the real-time duration)
    cloud: Path | None
    contacts_file: Path | None
    session: Path
    segments: list[Path] = field(default_factory=list)
    cloud_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    geometry: Any = None  # recognition.geometry.CloudGeometry of the cloud (base frame, table, skin, grid)
    table_method: str = "none"
    plan_source: str | None = None  # where the grid's box came from: camera, box or cloud
    abort: ExplorationAborted | None = None
    identical: bool | None = None  # replay only: same contacts as recorded, bit for bit
    recognition: dict[str, Any] | None = None
    damage: list[SessionDamage] = field(default_factory=list)  # replay only: where the session's files are damaged
    stopped_early: bool = False  # the anytime stop rule ended the session before the grid's end
    posteriors: list[Any] = field(default_factory=list)  # exploration.anytime.Posterior after every press (this run)

    def summary(self) -> dict[str, Any]:
        """JSON-able summary (``vtac explore --json``)."""
        out: dict[str, Any] = {
            "vertices": self.vertices,
            "completed": self.completed,
            "contacts": self.contacts,
            "points": self.points,
            "table_points": self.table_points,
            "aborts": self.aborts,
            "duration_s": round(self.duration_s, 3),
            "sim_duration_s": None if self.sim_duration_s is None else round(self.sim_duration_s, 3),
            "cloud": None if self.cloud is None else str(self.cloud),
            "contacts_file": None if self.contacts_file is None else str(self.contacts_file),
            "session": str(self.session),
            "segments": [str(s) for s in self.segments],
            "table_method": self.table_method,
            "plan": self.plan_source,
        }
        if self.table_method in TABLE_NOTES:
            out["table_note"] = TABLE_NOTES[self.table_method]
        if self.abort is not None:
            out["abort"] = {"reason": self.abort.reason, "vertex": self.abort.vertex, "message": str(self.abort)}
        if self.identical is not None:
            out["identical"] = self.identical
        if self.stopped_early:
            out["stopped_early"] = True
        if self.recognition is not None:
            out["recognition"] = self.recognition
        if self.damage:
            out["damage"] = [
                {"file": str(d.path), "kind": d.kind, "offset": d.offset, "vertex": d.vertex, "detail": d.detail}
                for d in self.damage
            ]
        return out


# ------------------------------------------------------------------------------------------- inputs


def load_calibration(path: str | None, serial_number: str | None) -> Any | None:
    """The skin's calibration file, checked against the skin's serial number (None without a file)."""
    if path is None:
        return None
    from calibration.model import SkinCalibration

    calibration = SkinCalibration.load(path, expected_serial=serial_number)
    calibration.require_usable_forces(str(path))  # before any motion: it would report no contact anywhere
    return calibration


def calibration_from_record(record: dict[str, Any]) -> Any | None:
    """The calibration a session recorded verbatim (None when it ran without one)."""
    content = record.get("content")
    if not content:
        return None
    from calibration.model import SkinCalibration

    return SkinCalibration.from_dict(json.loads(content), source=record.get("source") or "session")


def load_cell(config: SessionConfig, cell: str, skin_serial: str | None) -> tuple[SessionConfig, Any | None]:
    """The configuration with the cell calibration's table plane recorded in ``table.plane``, and the cell
    calibration (:class:`calibration.cell.CellCalibration`, None without ``cell_calibration``).

    The plane is not taken when the configuration already knows the table (``table.height`` or
    ``table.plane``). A cell calibration of another cell or skin, or one with neither a table plane nor a
    camera pose, is an error before any motion.
    """
    if config.cell_calibration is None:
        return config, None
    from calibration.cell import CellCalibration
    from calibration.errors import NotCalibratedError

    calibration = CellCalibration.load(config.cell_calibration, expected_cell=cell, expected_skin=skin_serial)
    if calibration.table is None and calibration.camera is None:
        raise NotCalibratedError(
            f"{config.cell_calibration}: neither a table plane nor a camera pose (run `vtac calibrate table` first)"
        )
    plane = calibration.table
    if plane is not None and config.table.height is None and config.table.plane is None:
        config = config.replace(table__plane=(*(float(v) for v in plane.normal), float(plane.offset)))
    return config, calibration


def skin_mounting(calibration: Any | None) -> np.ndarray:
    """``T_ee_skin`` (4, 4): the calibration's mounting, else the nominal one."""
    return np.asarray(getattr(calibration, "T_ee_skin", DEFAULT_T_EE_SKIN), dtype=np.float64)


def table_method(config: SessionConfig) -> str:
    """Where the table filter's plane comes from: ``calibration``, ``config`` or ``ransac``."""
    if config.table.plane is not None and config.cell_calibration is not None:
        return "calibration"
    if config.table.plane is not None or config.table.height is not None:
        return "config"
    return "ransac"


TABLE_NOTES = {
    "ransac": "no table calibration and no table.height: the table plane was fitted to the contacts by RANSAC",
}


def table_height_under(config: SessionConfig, xy_min: Sequence[float], xy_max: Sequence[float]) -> float | None:
    """The highest table z over a base-frame rectangle (m), from ``table.plane`` or ``table.height``."""
    table = config.table
    if table.plane is not None:
        nx, ny, nz, d = table.plane
        corners = [(x, y) for x in (xy_min[0], xy_max[0]) for y in (xy_min[1], xy_max[1])]
        return max(-(d + nx * x + ny * y) / nz for x, y in corners)
    return table.height


# A camera sees less of an object than is there (its lowest rim merges into the table's noise margin, and
# the far side may be hidden): a camera-planned box is grown by this much on every side, metres.
CAMERA_PLAN_MARGIN = 0.005


def camera_object_points(devices: Devices, T_base_camera: np.ndarray, seed: int = 0) -> np.ndarray:
    """The object's points in the base frame from one frame of the cell's camera (table removed), mapped
    through the camera pose the cell knows (calibrated, else its nominal mounting)."""
    from drivers.camera.segmentation import SegmentationError, segment_object

    assert devices.camera is not None
    frame = devices.camera.capture()
    try:
        points, _ = segment_object(frame.points, seed=seed)
    except SegmentationError as exc:
        raise PlanError(f"the cell's camera sees no object to plan over ({exc}); give grid.bbox_min/bbox_max") from None
    T = T_base_camera
    return np.asarray(points @ T[:3, :3].T + T[:3, 3])


def resolve_box(config: SessionConfig, devices: Devices | None, T_base_camera: np.ndarray | None = None) -> tuple[Box, str]:
    """The object's region and where it came from: the configured box (``box``), the visual cloud
    (``cloud``), else what the cell's camera sees (``camera``) through ``T_base_camera`` (default: the
    devices' nominal camera pose)."""
    grid = config.grid
    if T_base_camera is None and devices is not None:
        T_base_camera = devices.T_base_camera
    camera = devices is not None and devices.camera is not None and T_base_camera is not None
    if grid.bbox_min is not None and grid.bbox_max is not None:
        top = grid.top_z
        if top is None:
            if not camera:
                raise PlanError("grid.top_z is needed with a user box (the object's highest point, metres)")
            assert devices is not None and T_base_camera is not None
            top = box_from_cloud(camera_object_points(devices, T_base_camera, config.seed)).top_z
        return Box(grid.bbox_min, grid.bbox_max, float(top)).grown(grid.margin), "box"
    if grid.visual_cloud is not None:
        from recognition.clouds import load_points

        points = load_points(grid.visual_cloud)
        table = table_height_under(config, points[:, :2].min(axis=0), points[:, :2].max(axis=0)) if len(points) else None
        box = box_from_cloud(points, margin=grid.margin, table_height=table)
        return (box if grid.top_z is None else Box(box.xy_min, box.xy_max, grid.top_z)), "cloud"
    if camera:
        assert devices is not None and T_base_camera is not None
        points = camera_object_points(devices, T_base_camera, config.seed)
        table = table_height_under(config, points[:, :2].min(axis=0), points[:, :2].max(axis=0))
        box = box_from_cloud(points, margin=grid.margin + CAMERA_PLAN_MARGIN, table_height=table)
        return (box if grid.top_z is None else Box(box.xy_min, box.xy_max, grid.top_z)), "camera"
    raise PlanError("no object box: give grid.bbox_min/bbox_max (and top_z) or grid.visual_cloud")


def workspace_floor(limits: Any, T_ee_skin: np.ndarray) -> float:
    """The lowest skin height (base z, m) at which the end effector stays inside the workspace, tool down."""
    ee_above_skin = -float((TOOL_DOWN @ T_ee_skin[:3, 3])[2])
    return float(limits.workspace_min[2]) + 0.001 - ee_above_skin


def make_plan(config: SessionConfig, box: Box, table_height: float | None, floor_z: float | None = None) -> GridPlan:
    """The grid over ``box``; presses end ``FLOOR_BELOW_TABLE`` below a known table, else at ``floor_z``."""
    floor = floor_z if table_height is None else table_height - FLOOR_BELOW_TABLE
    g = config.grid
    return plan_grid(box, step=g.step, clearance=g.clearance, max_depth=config.press.max_depth, order=g.order, floor_z=floor)


# ------------------------------------------------------------------------------------------- outputs


def assemble_cloud(contacts: list[Contacts], config: SessionConfig) -> tuple[np.ndarray, TableFit, dict[str, np.ndarray]]:
    """All contacts in vertex order -> (object cloud, table fit, arrays for contacts.npz)."""
    contacts = sorted(contacts, key=lambda c: c.vertex)
    points = np.vstack([c.points for c in contacts]) if contacts else np.zeros((0, 3))
    arrays = {
        "points": points,
        "forces": np.vstack([c.forces for c in contacts]) if contacts else np.zeros((0, 3)),
        "modules": np.concatenate([c.modules for c in contacts]) if contacts else np.zeros(0, np.int64),
        "vertices": np.concatenate([np.full(len(c.modules), c.vertex, np.int64) for c in contacts])
        if contacts
        else np.zeros(0, np.int64),
    }
    fit = remove_table(points, config.table, seed=config.seed)
    arrays["table"] = ~fit.keep
    return np.ascontiguousarray(points[fit.keep]), fit, arrays


def cloud_geometry(config: SessionConfig, fit: TableFit) -> Any:
    """What the session knows of its cloud's geometry (:class:`recognition.geometry.CloudGeometry`).

    The cloud is in the robot base frame; the table is the plane the filter used; the skin is
    the nominal 6 x 6 grid at the session's contact threshold; the grid step is the plan's.
    """
    from recognition.geometry import CloudGeometry, PressPolicy, SkinGeometry

    up = (0.0, 0.0, 1.0) if fit.normal is None else tuple(float(v) for v in fit.normal)
    offset = fit.offset if fit.offset is not None else (None if config.table.height is None else -float(config.table.height))
    return CloudGeometry(
        sensor="skin", frame="base", up=up,  # type: ignore[arg-type]
        table_offset=None if offset is None else float(offset),
        skin=SkinGeometry(beta=float(config.press.beta)), grid_step=float(config.grid.step),
        press=PressPolicy(
            config.press.total_force, config.press.module_force_max, config.press.extra_depth, config.press.stiffness_z
        ),
    )


def contacts_path_for(cloud_path: Path) -> Path:
    """Where the contacts of ``cloud_path`` go: ``contacts.npz`` beside ``cloud.pcd``, else ``<stem>.contacts.npz``."""
    return cloud_path.parent / ("contacts.npz" if cloud_path.stem == "cloud" else f"{cloud_path.stem}.contacts.npz")


def output_paths(cloud_path: Path) -> list[Path]:
    """Every file :func:`write_outputs` may write for ``cloud_path``: the cloud, its contacts, its geometry sidecar."""
    from recognition.geometry import sidecar_path

    return [cloud_path, contacts_path_for(cloud_path), sidecar_path(cloud_path)]


def write_outputs(
    cloud: np.ndarray, arrays: dict[str, np.ndarray], cloud_path: Path, geometry: Any = None, *, overwrite: bool = False
) -> tuple[Path | None, Path]:
    """Write the cloud (if it has points), its geometry sidecar, and the contacts beside it, each atomically.

    The contacts go to :func:`contacts_path_for` (``contacts.npz`` for ``cloud.pcd``), the geometry
    (:mod:`recognition.geometry`) to ``<stem>.json``. Existing files are replaced only with ``overwrite``
    (then an empty cloud removes a stale cloud file).
    """
    from recognition.clouds import check_cloud_output, write_cloud
    from recognition.geometry import write_geometry

    _, contacts_path, sidecar = output_paths(cloud_path)
    check_cloud_output(cloud_path, overwrite=overwrite)
    if geometry is not None:
        check_output(sidecar, overwrite=overwrite)
    with atomic_output(contacts_path, overwrite=overwrite) as tmp, open(tmp, "wb") as handle:
        np.savez(handle, cloud=cloud, **arrays)  # type: ignore[arg-type]
    if len(cloud) == 0:
        cloud_path.unlink(missing_ok=True)
        return None, contacts_path
    written = write_cloud(cloud_path, cloud, overwrite=overwrite)
    if geometry is not None:
        write_geometry(cloud_path, geometry, overwrite=overwrite)
    return written, contacts_path


def check_session_output(output_dir: str | Path, *, overwrite: bool = False, cloud_name: str = "cloud.pcd") -> Path:
    """Check, before any device is opened or moved, that a new session may be recorded in ``output_dir``.

    A directory holding a session is refused (resume it instead: a recording is never replaced); its
    cloud, contacts and geometry files, if there are any without a session, only with ``overwrite``.
    Other files in the directory are no obstacle.
    """
    directory = Path(output_dir)
    if directory.is_dir() and any(directory.glob("session*.mcap")):
        raise SessionFileError(f"{directory}: holds a session already (resume it with --resume, or choose another directory)")
    names = [p.name for p in output_paths(directory / cloud_name)] + ["view.mcap"]  # exploration.viewlog.VIEW_NAME
    check_output_dir(directory, names, overwrite=overwrite)
    return directory


def check_replay_output(segments: list[Path], cloud_path: Path, *, overwrite: bool = False) -> None:
    """Check, before a replay, that its cloud and contacts may be written, and are none of the session's own files.

    The recording and the recorded ``cloud.pcd``/``contacts.npz``/``cloud.json`` are never replaced by a
    replay, even with ``overwrite``: a replay with another beta would otherwise silently stand in for what
    was measured.
    """
    from recognition.clouds import check_cloud_output

    recorded = [*segments, *output_paths(segments[0].parent / "cloud.pcd")]
    for path in output_paths(cloud_path):
        for own in recorded:
            if same_file(path, own) or path.resolve() == own.resolve():
                raise SessionFileError(
                    f"{path}: is the session's recorded {own.name}; a replay never replaces it (choose another output)"
                )
    check_cloud_output(cloud_path, overwrite=overwrite)
    for path in output_paths(cloud_path)[1:]:
        check_output(path, overwrite=overwrite)


# ------------------------------------------------------------------------------------------- recorded state


@dataclass
class RecordedSession:
    """A session read back: its start record, plan, and the contacts of the completed vertices.

    ``damage`` lists where files of the session stop being readable (their verified vertices are
    kept); ``lost`` the vertices below the last recovered one that no readable file holds.
    """

    segments: list[Path]
    logs: list[SessionLog]
    start: dict[str, Any]
    config: SessionConfig
    plan: GridPlan
    contacts: dict[int, Contacts]
    aborts: int
    damage: list[SessionDamage] = field(default_factory=list)
    stopped_early: bool = False  # its last segment ended on the anytime stop rule

    @property
    def completed(self) -> int:
        return len(self.contacts)

    @property
    def lost(self) -> list[int]:
        return [v for v in range(max(self.contacts, default=-1)) if v not in self.contacts]


def _recorded_contacts(log: SessionLog) -> dict[int, Contacts]:
    """The contacts of every vertex of one file that has a vertex-completed marker."""
    done = {p.get("vertex") for p in log.topic(VERTEX_DONE)}
    contacts: dict[int, Contacts] = {}
    for payload in log.topic("/exploration/contacts"):
        if payload.get("vertex") in done:
            try:
                contacts[payload["vertex"]] = Contacts.from_dict(payload)
            except (KeyError, TypeError, ValueError) as exc:
                raise SessionFileError(f"{log.path}: contacts of vertex {payload['vertex']} are unreadable ({exc})") from None
    return contacts


def read_recorded_session(session: str | Path) -> RecordedSession:
    """Read every segment of a session; completed vertices are those with a vertex-completed marker.

    A damaged file keeps the vertices verified before its damage (see
    :func:`~exploration.recording.read_session_file`); a resumption file damaged before its
    first message contributes nothing but its damage.
    """
    segments = session_segments(session)
    logs = [read_session_file(s, strict=(i == 0)) for i, s in enumerate(segments)]
    start = logs[0].first("/session/config")
    if start.get("format_version") not in READABLE_FORMATS:
        raise SessionFileError(
            f"{segments[0]}: session format {start.get('format_version')!r} "
            f"(this version reads {', '.join(map(str, READABLE_FORMATS))})"
        )
    try:
        config, plan = config_from_dict(start["config"]), GridPlan.from_dict(start["plan"])
    # ConfigError: a recorded configuration the configuration's own checks refuse (a damaged key) is a damaged file.
    except (KeyError, TypeError, ValueError, ConfigError) as exc:
        raise SessionFileError(f"{segments[0]}: the session's configuration or plan is unreadable ({exc!r})") from None
    contacts: dict[int, Contacts] = {}
    aborts = 0
    for log in logs:
        contacts.update(_recorded_contacts(log))
        aborts += sum(1 for e in log.topic("/exploration/event") if e.get("kind") == "abort")
        # A segment without an end or abort event was killed: it counts as an abort too.
        events = [e.get("kind") for e in log.topic("/exploration/event")]
        if "end" not in events and "abort" not in events:
            aborts += 1
    damage = [log.damage for log in logs if log.damage is not None]
    stopped = any(e.get("kind") == "end" and e.get("reason") == RECOGNISED for e in logs[-1].topic("/exploration/event"))
    recorded = RecordedSession(segments, logs, start, config, plan, contacts, aborts, damage, stopped)
    if max(contacts, default=-1) >= len(plan) or (recorded.lost and not damage):
        raise SessionFileError(f"{segments[0]}: completed vertices are not a prefix of the plan: {sorted(contacts)[:10]}...")
    return recorded


# ------------------------------------------------------------------------------------------- live sessions


def _identity_dict(identity: SkinIdentity) -> dict[str, Any]:
    return {
        "serial_number": identity.serial_number,
        "firmware_version": identity.firmware_version,
        "n_modules": identity.n_modules,
    }


def _abort_reason(exc: BaseException) -> str:
    if isinstance(exc, Terminated):
        return "terminated"
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted"
    if isinstance(exc, SafetyAbort):
        return exc.reason
    if isinstance(exc, SafetyLimitExceeded):
        return "force" if "force" in str(exc).lower() else "arm"
    if isinstance(exc, DeviceError):
        return "skin" if isinstance(exc, SkinError) else "arm"
    return "error"


def _check_skin_forces(devices: Devices, calibration: Any | None, timeout: float) -> DeviceClock:
    """Before any motion: the skin streams, its frames give forces; returns the device clock primed on them."""
    from exploration.controller import frame_forces

    try:
        frames = devices.skin.wait_frames(20, timeout=timeout + 1.0)
    except DeviceError as exc:
        raise ExplorationError(f"the skin does not stream ({type(exc).__name__}: {exc})") from exc
    try:
        frame_forces(frames, calibration)
    except ExplorationError:
        raise ExplorationError(
            f"the skin's frames carry no forces ({devices.skin_transport} stream of counts only): give a calibration "
            "file with force models (vtac calibrate force)"
        ) from None
    clock = DeviceClock(scale=devices.skin_clock_scale)
    for frame in frames:
        clock.update(frame)
    return clock


def run_session(
    config: SessionConfig,
    devices: Devices,
    output_dir: str | Path,
    *,
    progress: ProgressCallback | None = None,
    resume: bool = False,
    cloud_name: str = "cloud.pcd",
    overwrite: bool = False,
    live: Any = None,
    anytime: Any = None,
) -> SessionResult:
    """Explore the object with the devices and write the session directory.

    Parameters
    ----------
    config
        The session configuration (ignored on resume: the recorded one is used).
    devices
        Connected devices; not closed here.
    output_dir
        Session directory; must not hold a session unless ``resume``.
    progress
        Called after every vertex.
    resume
        Continue the session in ``output_dir`` after its last completed vertex.
    overwrite
        Replace a cloud and contacts file found in ``output_dir`` without a session
        (:func:`check_session_output`); a session is never replaced.
    live
        A live view (:class:`exploration.live.LiveStandard`): sees every record and skin frame of this run.
    anytime
        An :class:`exploration.anytime.AnytimeRecognizer`: the posterior after every press is recorded
        (``/exploration/recognition``, before the press's completed marker, so its checksum covers it) and
        the session ends, the arm at its approach height, as soon as its stop rule holds.

    Returns
    -------
    SessionResult
        With ``abort`` (an :class:`~exploration.errors.ExplorationAborted`) set if the session was
        aborted: the arm retracted, the file closed, the completed vertices' outputs written.

    Raises
    ------
    ExplorationError
        Before any motion: an invalid plan (:class:`~exploration.errors.PlanError`), an existing or
        unreadable session (:class:`~exploration.errors.SessionFileError`), a skin that does not stream
        forces. :class:`~calibration.errors.CalibrationError` for a calibration file of another skin.
    """
    started = time.monotonic()
    output_dir = Path(output_dir)
    previous: RecordedSession | None = None
    identity = devices.skin.identify()
    if resume:
        previous = read_recorded_session(output_dir)
        config = previous.config
        plan = previous.plan
        plan_source = previous.logs[0].first("/session/config").get("plan_source")
        calibration = calibration_from_record(previous.logs[0].first("/session/calibration"))
        if calibration is not None and calibration.serial_number != identity.serial_number:
            raise SessionFileError(
                f"session was recorded with skin {calibration.serial_number}, this skin is {identity.serial_number}"
            )
        if previous.completed == len(plan):
            raise SessionFileError(f"{output_dir}: the session is complete ({len(plan)} vertices); nothing to resume")
        if previous.lost:
            lost = previous.lost
            raise SessionFileError(
                f"{output_dir}: vertices {lost[0]}-{lost[-1]} are lost to damage ({previous.damage[0]}) while later ones "
                "are recorded; a resumption cannot fill them"
            )
        path = next_segment_path(output_dir)
        first_vertex = previous.completed
    else:
        check_session_output(output_dir, overwrite=overwrite, cloud_name=cloud_name)
        calibration = load_calibration(config.calibration, identity.serial_number)
        # The table as the cell measured it, recorded in the configuration so that the table filter, a
        # replay and a resumption all use this one plane instead of a RANSAC guess that takes the lower
        # level of a two-level object for the table.
        config, cell_calibration = load_cell(config, devices.cell, identity.serial_number)
        camera_pose = getattr(getattr(cell_calibration, "camera", None), "T_base_camera", None)
        box, plan_source = resolve_box(config, devices, camera_pose)
        # Without a known table, presses may go as deep as the workspace lets the arm (the press stops on force).
        floor = workspace_floor(devices.arm.limits, skin_mounting(calibration))
        plan = make_plan(config, box, table_height_under(config, box.xy_min, box.xy_max), floor)
        path = output_dir / "session.mcap"
        first_vertex = 0
        world = devices.description.get("world")
        if world and "object" in world:  # record the resolved object so a resumption rebuilds the same world
            config = config.replace(object=ObjectConfig(world["object"], tuple(world["pose"])))  # type: ignore[arg-type]
    T_ee_skin = skin_mounting(calibration)
    positions = module_positions_ee(calibration, T_ee_skin)
    check_workspace(plan, devices.arm.limits, T_ee_skin)
    if calibration is not None and getattr(calibration, "has_force", False):
        devices.skin.set_calibration(calibration)

    clock = _check_skin_forces(devices, calibration, config.press.frame_timeout)
    # ---- standard messages (docs/visualization.md): view.mcap as the session runs (from the recording when
    # resumed), and the live view; listeners before the first record, which sets their clock
    from exploration.viewlog import VIEW_NAME, ViewFeed, finish_view

    view = None if resume else ViewFeed(output_dir / VIEW_NAME, overwrite=overwrite)
    feeds = [f for f in (view, live) if f is not None]
    try:
        writer = SessionWriter(path)
    except BaseException:
        if view is not None:
            view.discard()
        raise
    for feed in feeds:
        writer.add_listener(feed.record)
        devices.skin.add_listener(feed.frame)
    # ----
    sim_start = devices.sim_time() if devices.sim_time else None
    segment = 0 if previous is None else len(previous.segments)
    writer.write(
        "/session/config",
        {
            "format_version": FORMAT_VERSION,
            "segment": segment,
            "first_vertex": first_vertex,
            "wall_time": datetime.datetime.now(datetime.timezone.utc).isoformat(),
            "config": config.to_dict(),
            "plan": plan.to_dict(),
            "plan_source": plan_source,
            "T_ee_skin": T_ee_skin.tolist(),
            "skin": {**_identity_dict(identity), "transport": devices.skin_transport, **devices.description.get("skin", {})},
            "arm": {"limits": limits_to_dict(devices.arm.limits), **devices.description.get("arm", {})},
            "world": devices.description.get("world"),
        },
    )
    calibration_source = None if previous is not None else config.calibration
    content = None
    if calibration is not None:
        content = json.dumps(calibration.to_dict()) if hasattr(calibration, "to_dict") else None
    writer.write(
        "/session/calibration",
        {
            "serial_number": getattr(calibration, "serial_number", identity.serial_number),
            "source": calibration_source,
            "content": content,
            "module_positions_ee": positions.tolist(),
        },
    )

    def record_raw(host_time_ns: int, chunk: Any) -> None:
        transport, data = encode_raw_chunk(chunk)
        writer.write("/skin/raw", {"host_time_ns": host_time_ns, "transport": transport, "data": data}, log_time_ns=host_time_ns)

    devices.add_raw_listener(record_raw)
    arm = RecordingArm(devices.arm, writer)

    def tare_rejected(vertex: int, message: str) -> None:
        writer.write("/exploration/event", {"kind": "warning", "vertex": vertex, "reason": "tare-rejected", "message": message})

    controller = Controller(
        arm,  # type: ignore[arg-type]
        devices.skin,
        plan,
        config.press,
        positions,
        T_ee_skin,
        calibration=calibration,
        writer=writer,
        press_measure=devices.press_measure,
        on_tare_rejected=tare_rejected,
        clock=clock,
    )
    contacts: dict[int, Contacts] = dict(previous.contacts) if previous else {}
    total_contacts = sum(len(c.modules) for c in contacts.values())
    abort: ExplorationAborted | None = None
    vertex: int | None = None
    stopped = False
    try:
        writer.write("/exploration/event", {"kind": "start", "vertex": first_vertex, "reason": None, "message": None}, flush=True)
        if progress:
            progress(Progress(first_vertex, len(plan), None, 0, total_contacts))
        controller.prepare()
        for vertex in range(first_vertex, len(plan)):
            result = controller.explore_vertex(vertex)
            payload = result.contacts.to_dict()
            press = result.press
            payload["press"] = {"reason": press.reason, "depth": press.depth, "max_force": press.max_force}
            writer.write("/exploration/contacts", payload)
            posterior = None
            if anytime is not None:
                posterior = anytime.update({**contacts, vertex: result.contacts}, vertex, len(plan))
                writer.write(RECOGNITION, posterior.to_dict(anytime.rule))
            writer.write("/exploration/vertex_done", {"vertex": vertex, "contacts": len(result.contacts.modules)}, flush=True)
            contacts[vertex] = result.contacts
            total_contacts += len(result.contacts.modules)
            completed_vertex = vertex
            vertex = vertex + 1 if vertex + 1 < len(plan) else None  # what an interruption from here on interrupts
            if progress:
                progress(
                    Progress(completed_vertex + 1, len(plan), completed_vertex, len(result.contacts.modules), total_contacts)
                )
            if posterior is not None and posterior.decided:
                stopped = True  # the arm is at the approach height above this vertex: clear of the object
                break
        vertex = None
    except (Exception, KeyboardInterrupt) as exc:  # every failure, expected or not, retracts the arm
        reason = _abort_reason(exc)
        retracted = controller.retract()
        where = f"vertex {vertex}" if vertex is not None else ("the end" if len(contacts) == len(plan) else "start")
        if vertex is not None:
            x, y = plan.vertices[vertex]
            where += f" ({x:.3f}, {y:.3f}) m"
        what = {"interrupted": "interrupted (Ctrl-C)", "terminated": "terminated (SIGTERM)"}.get(
            reason, f"{type(exc).__name__}: {exc}"
        )
        message = (
            f"aborted at {where} after {len(contacts)} of {len(plan)} vertices: {what}; "
            f"arm {'retracted' if retracted else 'NOT retracted'}; session {path} (resume with --resume)"
        )
        writer.write("/exploration/event", {"kind": "abort", "vertex": vertex, "reason": reason, "message": message}, flush=True)
        abort = ExplorationAborted(
            message, reason=reason, vertex=vertex, completed=len(contacts), session=str(path), retracted=retracted
        )
        abort.__cause__ = exc
    finally:
        devices.remove_raw_listener(record_raw)
        for feed in feeds:
            writer.remove_listener(feed.record)
            remove = getattr(devices.skin, "remove_listener", None)
            if remove is not None:
                remove(feed.frame)
        if abort is None:
            writer.write("/exploration/event", {"kind": "end", "vertex": None, "reason": RECOGNISED if stopped else None,
                                                "message": None})
        writer.close()

    cloud, fit, arrays = assemble_cloud(list(contacts.values()), config)
    geometry = cloud_geometry(config, fit)
    cloud_path, contacts_path = write_outputs(
        cloud, arrays, output_dir / cloud_name, geometry, overwrite=overwrite or resume
    )
    finish_view(view, output_dir, cloud, overwrite=overwrite or resume)  # standard messages: view.mcap
    if live is not None:
        live.cloud(cloud)
    aborts = (previous.aborts if previous else 0) + (1 if abort else 0)
    sim_end = devices.sim_time() if devices.sim_time else None
    return SessionResult(
        vertices=len(plan),
        completed=len(contacts),
        contacts=len(arrays["points"]),
        points=len(cloud),
        table_points=int(arrays["table"].sum()),
        aborts=aborts,
        duration_s=time.monotonic() - started,
        sim_duration_s=None if sim_start is None or sim_end is None else sim_end - sim_start,
        cloud=cloud_path,
        contacts_file=contacts_path,
        session=output_dir / "session.mcap",
        segments=session_segments(output_dir),
        cloud_points=cloud,
        geometry=geometry,
        table_method=table_method(config),
        plan_source=plan_source,
        abort=abort,
        stopped_early=stopped,
        posteriors=list(anytime.history) if anytime is not None else [],
    )


# ------------------------------------------------------------------------------------------- replay


def replay_session(
    session: str | Path,
    output: str | Path | None = None,
    *,
    overwrite: bool = False,
    beta: float | None = None,
    calibration: str | None = None,
    progress: ProgressCallback | None = None,
    anytime: Any = None,
) -> SessionResult:
    """Run the controller again on replay devices built from a recording and rebuild the cloud.

    With the recorded settings the contacts are the recorded ones bit for bit
    (``identical`` in the result); ``beta`` or ``calibration`` recompute them from the raw
    skin stream (the motions stay the recorded ones).

    Parameters
    ----------
    session
        Session directory or file.
    output
        Cloud file to write (default ``replay.pcd`` in the session directory), its contacts beside it;
        never one of the session's own files (:func:`check_replay_output`).
    overwrite
        Replace existing output files.
    anytime
        An :class:`exploration.anytime.AnytimeRecognizer` fed every replayed press as the session fed it:
        its ``history`` is the posterior after each (see :func:`exploration.anytime.compare_decisions`).
    """
    started = time.monotonic()
    segments = session_segments(session)
    cloud_path = Path(output) if output is not None else segments[0].parent / "replay.pcd"
    check_replay_output(segments, cloud_path, overwrite=overwrite)
    recorded = read_recorded_session(session)
    config = recorded.config
    if beta is not None:
        # The motions are the recorded ones: only the contact threshold matters, so a beta above the
        # recorded per-module press cap is fine here.
        cap = config.press.module_force_max
        config = config.replace(press__beta=beta, press__module_force_max=cap if cap is None or cap > beta else None)
    contacts: dict[int, Contacts] = {}
    total = len(recorded.plan)
    total_contacts = 0
    for log in recorded.logs:
        done = [p["vertex"] for p in log.topic(VERTEX_DONE)]
        if not done:
            continue
        start = log.first("/session/config")
        skin_record = start.get("skin", {})
        identity = SkinIdentity(str(skin_record.get("serial_number", "")), str(skin_record.get("firmware_version", "")), 36)
        if calibration is not None:
            cal = load_calibration(calibration, identity.serial_number)
        else:
            cal = calibration_from_record(log.first("/session/calibration"))
        T_ee_skin = np.asarray(getattr(cal, "T_ee_skin", start.get("T_ee_skin", DEFAULT_T_EE_SKIN)), dtype=np.float64)
        positions = module_positions_ee(cal, T_ee_skin)
        arm = ReplayArm(log.topic("/arm/command"), log.topic("/arm/result"), limits_from_dict(start["arm"]["limits"]))
        transport = skin_record.get("transport", "serial")
        skin = session_skin(log.topic("/skin/raw"), log.topic("/skin/acquisition"), identity, transport)
        recorded_tare = any(a.get("purpose") == "tare" for a in log.topic("/skin/acquisition"))
        controller = Controller(
            arm,
            skin,
            recorded.plan,
            config.press,
            positions,
            T_ee_skin,
            calibration=cal,
            tare=recorded_tare,  # type: ignore[arg-type]
        )
        controller.prepare()
        for vertex in range(int(start["first_vertex"]), max(done) + 1):
            result = controller.explore_vertex(vertex)
            contacts[vertex] = result.contacts
            total_contacts += len(result.contacts.modules)
            if anytime is not None:
                anytime.update(contacts, vertex, total)
            if progress:
                progress(Progress(len(contacts), total, vertex, len(result.contacts.modules), total_contacts))
    identical = beta is None and calibration is None and _same_contacts(contacts, recorded.contacts)
    cloud, fit, arrays = assemble_cloud(list(contacts.values()), config)
    written, contacts_path = write_outputs(cloud, arrays, cloud_path, cloud_geometry(config, fit), overwrite=overwrite)
    return SessionResult(
        vertices=total,
        completed=len(contacts),
        contacts=len(arrays["points"]),
        points=len(cloud),
        table_points=int(arrays["table"].sum()),
        aborts=recorded.aborts,
        duration_s=time.monotonic() - started,
        sim_duration_s=None,
        cloud=written,
        contacts_file=contacts_path,
        session=recorded.segments[0],
        segments=recorded.segments,
        cloud_points=cloud,
        table_method=table_method(config),
        plan_source=recorded.logs[0].first("/session/config").get("plan_source"),
        identical=identical if beta is None and calibration is None else None,
        damage=recorded.damage,
        stopped_early=recorded.stopped_early,
        posteriors=list(anytime.history) if anytime is not None else [],
        geometry=cloud_geometry(config, fit),
    )


def _same_contacts(a: dict[int, Contacts], b: dict[int, Contacts]) -> bool:
    if sorted(a) != sorted(b):
        return False
    for vertex in a:
        x, y = a[vertex], b[vertex]
        if not (
            np.array_equal(x.modules, y.modules)
            and np.array_equal(x.points, y.points)
            and np.array_equal(x.forces, y.forces)
            and np.array_equal(x.T_base_ee, y.T_base_ee)
        ):
            return False
    return True


def recognise(
    model: str | Path | Any, cloud: np.ndarray, geometry: Any = None, name: str = "the tactile cloud"
) -> dict[str, Any]:
    """Label and score of a tactile cloud with a trained model: a model file or a loaded recognizer.

    Load the model before exploring (:func:`recognition.model_io.load_model`), so that a file that is
    not a model is refused before the arm moves. ``geometry`` is the session's
    :class:`~recognition.geometry.CloudGeometry` of the cloud (its table plane, skin and grid), for the
    pipelines that use it.
    """
    from recognition.model_io import load_model

    if len(cloud) == 0:
        raise ExplorationError("the session produced no points to recognise")
    recognizer = load_model(model) if isinstance(model, str | Path) else model
    predictions = recognizer.predict([cloud], names=[name], geometries=[geometry])
    result = predictions.per_cloud()[0]
    label = result["label"]
    out = {"label": label, "score": result["scores"].get(label), "scores": result["scores"]}
    if "decision" in result:
        # A calibrated model: the decision may be "unknown" (the unknown-object score rejects the cloud).
        out.update(label=result["decision"], **{"class": label}, confidence=result["confidence"],
                   unknown=result["unknown"], rejected=result["decision"] != label, probabilities=result["probabilities"])
    return out
