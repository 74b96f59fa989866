"""A session directory: its outputs (the cloud, the contacts, the geometry sidecar) and its recording read back.

    DIR/session.mcap             the recording (see docs/exploration.md for its channels)
    DIR/session.resume-N.mcap    one more file per resumption
    DIR/cloud.pcd                the tactile cloud, table removed (float32 PCD, as PCL writes it)
    DIR/contacts.npz             every contact: points (float64), forces, modules, vertex ids, table mask
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from exploration.config import SessionConfig, config_from_dict
from exploration.contacts import Contacts
from exploration.errors import ConfigError, ExplorationAborted, SessionFileError
from exploration.grid import GridPlan
from exploration.recording import session_segments
from exploration.recording_reader import SessionDamage, SessionLog, read_session_file
from exploration.recording_schema import READABLE_FORMATS, VERTEX_DONE
from exploration.setup import TABLE_NOTES
from exploration.table import TableFit, remove_table
from outputs import atomic_output, check_output, check_output_dir, same_file
from recognition.clouds import check_cloud_output, write_cloud
from recognition.geometry import CloudGeometry, PressPolicy, SkinGeometry, sidecar_path, write_geometry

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
    return [cloud_path, contacts_path_for(cloud_path), sidecar_path(cloud_path)]


def write_outputs(
    cloud: np.ndarray, arrays: dict[str, np.ndarray], cloud_path: Path, geometry: Any = None, *, overwrite: bool = False
) -> tuple[Path | None, Path]:
    """Write the cloud (if it has points), its geometry sidecar, and the contacts beside it, each atomically.

    The contacts go to :func:`contacts_path_for` (``contacts.npz`` for ``cloud.pcd``), the geometry
    (:mod:`recognition.geometry`) to ``<stem>.json``. Existing files are replaced only with ``overwrite``
    (then an empty cloud removes a stale cloud file).
    """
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
