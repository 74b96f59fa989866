"""A session's standard messages (``view.mcap``): what Foxglove, ``ros2 bag play`` and Rerun show of it.

:class:`ViewBuilder` turns a session's records (the messages of ``session.mcap``, as written or
as read back) and its decoded skin frames into ROS 2 messages (:mod:`exploration.rosmsgs`) and
hands them to sinks: :class:`McapSink` writes a chunked, indexed, zstd-compressed MCAP file, the
live sinks (:mod:`exploration.live`) serve them while the session runs. One builder serves both,
so the live view, the file a session leaves and ``vtac export`` of an older session carry the
same channels (docs/visualization.md):

- ``/tf_static`` ``tf2_msgs/msg/TFMessage``: flange -> skin (``T_ee_skin``);
- ``/tf`` ``tf2_msgs/msg/TFMessage``: base -> flange at every measured arm state;
- ``/arm/pose`` ``geometry_msgs/msg/PoseStamped``: the measured flange pose (base frame);
- ``/arm/wrench`` ``geometry_msgs/msg/WrenchStamped``: the measured external wrench (base frame, N, N m);
- ``/skin/forces`` ``sensor_msgs/msg/Image``: the 6 x 6 module force norms (``32FC1``, N), every frame;
- ``/exploration/contacts`` ``sensor_msgs/msg/PointCloud2``: one press's contacts, x y z (base frame, m),
  fx fy fz (skin frame, N), force (norm, N), module, vertex;
- ``/exploration/cloud`` ``sensor_msgs/msg/PointCloud2``: the tactile cloud, table removed (``cloud.pcd``);
- ``/exploration/vertices`` ``visualization_msgs/msg/MarkerArray``: the planned vertices (grey), then each
  completed one (green, red for a press that found no contact).

Log times and header stamps are wall-clock nanoseconds (the session's monotonic log times shifted
by the offset its start record gives: ``wall_time`` against the start message's log time); device
clocks stay in ``session.mcap``, which remains the source of truth for replay.
"""

from __future__ import annotations

import datetime
import heapq
import logging
import os
import threading
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np

from calibration.skin_forces import force_model, frame_forces
from exploration import rosmsgs
from exploration.errors import SessionFileError
from exploration.recording import session_segments
from exploration.recording_schema import VERTEX_DONE
from exploration.replay import decode_recording
from exploration.rosmsgs import BASE, FLANGE, SKIN, Standard
from exploration.sessiondir import assemble_cloud, read_recorded_session
from exploration.setup import calibration_from_record
from outputs import PendingOutput

log = logging.getLogger(__name__)

VIEW_NAME = "view.mcap"
PROFILE = "ros2"
CHUNK_SIZE = 1 << 20  # bytes of messages per chunk before compression: about 1 s of a session's messages
_PLANNED_RGBA = (0.6, 0.6, 0.6, 0.5)
_CONTACT_RGBA = (0.1, 0.8, 0.2, 1.0)
_EMPTY_RGBA = (0.9, 0.2, 0.1, 1.0)  # a press that found nothing >= beta


# topic -> message type of every channel (the table above); live sinks advertise them all up front.
TOPICS: dict[str, str] = {
    "/tf_static": rosmsgs.TF_MESSAGE,
    "/tf": rosmsgs.TF_MESSAGE,
    "/arm/pose": rosmsgs.POSE_STAMPED,
    "/arm/wrench": rosmsgs.WRENCH_STAMPED,
    "/skin/forces": rosmsgs.IMAGE,
    "/exploration/contacts": rosmsgs.POINT_CLOUD2,
    "/exploration/cloud": rosmsgs.POINT_CLOUD2,
    "/exploration/vertices": rosmsgs.MARKER_ARRAY,
}


class Sink(Protocol):
    def emit(self, message: Standard) -> None: ...


def wall_offset_ns(start: dict[str, Any], start_log_time_ns: int) -> int:
    """Wall-clock minus log-time nanoseconds of a session file, from its start record's ``wall_time``."""
    text = start.get("wall_time")
    try:
        wall = datetime.datetime.fromisoformat(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise SessionFileError(f"the session's start record has no ISO 8601 wall_time ({text!r})") from None
    if wall.tzinfo is None:
        wall = wall.replace(tzinfo=datetime.timezone.utc)
    seconds = int(wall.timestamp())
    wall_ns = seconds * 1_000_000_000 + wall.microsecond * 1000
    return wall_ns - int(start_log_time_ns)


class ViewBuilder:
    """Session records and skin frames in, standard messages out to every sink.

    Not thread-safe: its callers (:class:`ViewFeed`, :class:`exploration.live.LiveStandard`) serialise the calls.
    """

    def __init__(self, sinks: Sequence[Sink]) -> None:
        self.sinks = list(sinks)
        self.offset_ns: int | None = None
        self.messages = 0
        self._plan_top: float = 0.0
        self._vertices: np.ndarray = np.zeros((0, 2))
        self._contacts: dict[int, int] = {}

    def _emit(self, topic: str, typename: str, message: Any, log_time_ns: int, data: bytes | None = None) -> None:
        standard = Standard(topic, typename, message, log_time_ns, data)
        for sink in self.sinks:
            sink.emit(standard)
        self.messages += 1

    def record(self, topic: str, payload: dict[str, Any], log_time_ns: int) -> None:
        """One message of the session file (``session.mcap`` topic, JSON payload, monotonic log time)."""
        if topic == "/session/config":
            self._start(payload, log_time_ns)
            return
        if self.offset_ns is None:
            return  # nothing is placed on the wall clock before the session's start record
        now = log_time_ns + self.offset_ns
        if topic == "/arm/state":
            T = np.asarray(payload["T_base_ee"], dtype=np.float64)
            self._emit("/tf", rosmsgs.TF_MESSAGE, rosmsgs.tf_message([rosmsgs.transform_stamped(T, BASE, FLANGE, now)]), now)
            self._emit("/arm/pose", rosmsgs.POSE_STAMPED, rosmsgs.pose_stamped(T, now), now)
            self._emit("/arm/wrench", rosmsgs.WRENCH_STAMPED, rosmsgs.wrench_stamped(np.asarray(payload["wrench"]), now), now)
        elif topic == "/exploration/contacts":
            self.contacts(payload, now)
        elif topic == "/exploration/vertex_done":
            vertex = int(payload["vertex"])
            if 0 <= vertex < len(self._vertices):
                found = self._contacts.get(vertex, 0)
                centre = np.array([[*self._vertices[vertex], self._plan_top]])
                rgba = np.array([_CONTACT_RGBA if found else _EMPTY_RGBA])
                markers = rosmsgs.sphere_markers(centre, np.array([vertex]), "done", rgba, 0.006, now)
                self._emit("/exploration/vertices", rosmsgs.MARKER_ARRAY, markers, now)

    def _start(self, payload: dict[str, Any], log_time_ns: int) -> None:
        self.offset_ns = wall_offset_ns(payload, log_time_ns)
        now = log_time_ns + self.offset_ns
        T_ee_skin = np.asarray(payload.get("T_ee_skin", np.eye(4)), dtype=np.float64)
        static = rosmsgs.tf_message([rosmsgs.transform_stamped(T_ee_skin, FLANGE, SKIN, now)])
        self._emit("/tf_static", rosmsgs.TF_MESSAGE, static, now)
        plan = payload.get("plan") or {}
        self._vertices = np.asarray(plan.get("vertices", []), dtype=np.float64).reshape(-1, 2)
        self._plan_top = float((plan.get("box") or {}).get("top_z", plan.get("approach_z", 0.0)))
        first = int(payload.get("first_vertex", 0))
        if len(self._vertices) > first:
            ids = np.arange(first, len(self._vertices))
            centres = np.column_stack([self._vertices[first:], np.full(len(ids), self._plan_top)])
            rgba = np.tile(_PLANNED_RGBA, (len(ids), 1))
            markers = rosmsgs.sphere_markers(centres, ids, "plan", rgba, 0.004, now)
            self._emit("/exploration/vertices", rosmsgs.MARKER_ARRAY, markers, now)

    def contacts(self, payload: dict[str, Any], now_ns: int) -> None:
        vertex = int(payload["vertex"])
        modules = np.asarray(payload["modules"], dtype=np.int64)
        points = np.asarray(payload["points"], dtype=np.float64).reshape(-1, 3)
        forces = np.asarray(payload["forces"], dtype=np.float64).reshape(-1, 3)
        self._contacts[vertex] = len(modules)
        cloud = rosmsgs.point_cloud2(
            points, now_ns, BASE, fx=forces[:, 0], fy=forces[:, 1], fz=forces[:, 2],
            force=np.linalg.norm(forces, axis=1), module=modules.astype(np.uint32),
            vertex=np.full(len(modules), vertex, np.uint32),
        )  # fmt: skip
        self._emit("/exploration/contacts", rosmsgs.POINT_CLOUD2, cloud, now_ns)

    def skin_forces(self, forces: np.ndarray, host_time_ns: int) -> None:
        """One skin frame's module forces ``(36, 3)`` N, received at ``host_time_ns`` (monotonic)."""
        if self.offset_ns is None:
            return
        now = host_time_ns + self.offset_ns
        f = np.asarray(forces, dtype=np.float64).reshape(36, 3)
        norms = np.sqrt(np.einsum("ij,ij->i", f, f))
        self._emit("/skin/forces", rosmsgs.IMAGE, None, now, rosmsgs.force_image_cdr(norms, now))

    def cloud(self, points: np.ndarray, now_ns: int) -> None:
        """The session's tactile cloud (table removed), at wall-clock ``now_ns``."""
        self._emit("/exploration/cloud", rosmsgs.POINT_CLOUD2, rosmsgs.point_cloud2(points, now_ns, BASE), now_ns)


class McapSink:
    """Standard messages into a chunked, indexed, zstd-compressed MCAP stream (profile ``ros2``)."""

    def __init__(self, stream: IO[bytes], chunk_size: int = CHUNK_SIZE) -> None:
        from mcap.writer import CompressionType, IndexType, Writer

        self._writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
        self._writer.start(profile=PROFILE, library="vtac")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}

    def _channel(self, topic: str, typename: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            schema = self._schemas.get(typename)
            if schema is None:
                schema = self._writer.register_schema(typename, "ros2msg", rosmsgs.msgdef(typename).encode())
                self._schemas[typename] = schema
            channel = self._channels[topic] = self._writer.register_channel(topic, "cdr", schema)
            self._sequence[topic] = 0
        return channel

    def emit(self, message: Standard) -> None:
        channel = self._channel(message.topic, message.typename)
        self._sequence[message.topic] += 1
        self._writer.add_message(
            channel, log_time=message.log_time_ns, publish_time=message.log_time_ns,
            data=message.cdr(), sequence=self._sequence[message.topic],
        )  # fmt: skip

    def finish(self) -> None:
        self._writer.finish()


# ------------------------------------------------------------------------------------------- as the session runs


class ViewFeed:
    """``view.mcap`` written as a session runs: its records (a session-writer listener) and its skin's frames.

    The frames are the skin driver's, as decoded live, of the raw chunks the session records: the
    frames a later :func:`write_view` decodes from the recording (but for a frame cut by the
    recording's start). The file is a temporary one beside the target until :meth:`finish` commits
    it. Thread-safe; a failure is kept (:attr:`error`), never raised into the session, and
    :func:`finish_view` then rebuilds the file from the recording.
    """

    def __init__(self, path: Path, *, overwrite: bool = False) -> None:
        self.pending = PendingOutput(path, overwrite=overwrite)
        self._handle = open(self.pending.temporary, "wb")  # noqa: SIM115 - closed by finish() or discard()
        self.sink = McapSink(self._handle)
        self.builder = ViewBuilder([self.sink])
        self.error: BaseException | None = None
        self._lock = threading.Lock()
        # Host times of the first and the latest recorded raw chunk, ns: a driver records a chunk before it
        # publishes the frames it completes, which carry the chunk's host time.
        self._raw_from: int | None = None
        self._raw_to = 0
        self._last_ns = 0

    def _guarded(self, call: Any, *args: Any) -> None:
        with self._lock:
            if self.error is not None:
                return
            try:
                call(*args)
            except Exception as exc:
                self.error = exc

    def record(self, topic: str, payload: dict[str, Any], log_time_ns: int) -> None:
        self._last_ns = max(self._last_ns, log_time_ns)
        if topic == "/skin/raw":
            self._raw_to = int(payload["host_time_ns"])
            if self._raw_from is None:
                self._raw_from = self._raw_to
            return
        self._guarded(self.builder.record, topic, payload, log_time_ns)

    def frame(self, frame: Any) -> None:
        raw_from = self._raw_from
        if raw_from is not None and frame.forces is not None and raw_from <= frame.host_time_ns <= self._raw_to:
            self._guarded(self.builder.skin_forces, frame.forces, frame.host_time_ns)

    def finish(self, cloud: np.ndarray) -> Path:
        """Add the cloud, write the summary, commit the file."""
        with self._lock:
            if self.error is not None:
                raise self.error
            if self.builder.offset_ns is not None:
                self.builder.cloud(cloud, self._last_ns + self.builder.offset_ns)
            self.sink.finish()
            self._handle.close()
        return self.pending.commit()

    def discard(self) -> None:
        self._handle.close()
        self.pending.discard()


def finish_view(feed: ViewFeed | None, session: Path, cloud: np.ndarray, *, overwrite: bool) -> Path:
    """Commit the view a session wrote as it ran, else (a resumption, a failed feed) build it from the recording."""
    if feed is not None:
        try:
            return feed.finish(cloud)
        except Exception as exc:
            feed.discard()
            log.warning("view.mcap written as the session ran failed (%s); rebuilding it from the recording", exc)
    return write_view(session, Path(session) / VIEW_NAME, overwrite=overwrite, cloud=cloud).path


# ------------------------------------------------------------------------------------------- from a recording


@dataclass
class ViewResult:
    """What :func:`write_view` wrote: the file, the vertices it holds of the plan, where the recording stopped."""

    path: Path
    completed: int
    planned: int
    messages: int
    damage: list[Any] = field(default_factory=list)  # exploration.recording.SessionDamage of each damaged file


def _timed_records(log: Any, frames: Iterable[tuple[int, np.ndarray]]) -> Iterator[tuple[int, int, str, Any]]:
    """The file's messages and its frames' forces, merged in monotonic time (file order kept for equal times)."""
    records = ((m.log_time_ns, i, m.topic, m.payload) for i, m in enumerate(log.messages) if m.topic != "/skin/raw")
    skin = ((t, -1, "", f) for t, f in frames)
    yield from heapq.merge(records, skin, key=lambda r: (r[0], r[1]))


def _segment_frames(log: Any, calibration: Any) -> list[tuple[int, np.ndarray]]:
    """(host time ns, forces (36, 3) N) of every frame the file's raw skin stream decodes to."""
    raw = log.topic("/skin/raw")
    if not raw:
        return []
    transport = log.first("/session/config").get("skin", {}).get("transport", "serial")
    frames = decode_recording(raw, transport)
    model = force_model(calibration)
    if model is None and any(f.forces is None for f in frames):
        return []  # a counts-only stream without force models: no forces to show
    forces = frame_forces(frames, model)
    return [(f.host_time_ns, forces[i]) for i, f in enumerate(frames)]


def feed_recording(builder: ViewBuilder, recorded: Any, cloud: np.ndarray) -> None:
    """Every file of a read-back session (:class:`~exploration.sessiondir.RecordedSession`), then its cloud."""
    last = 0
    for log in recorded.logs:
        if not log.messages:
            continue
        done = {p.get("vertex") for p in log.topic(VERTEX_DONE)}
        calibration = calibration_from_record(log.first("/session/calibration")) if log.topic("/session/calibration") else None
        for time_ns, _, topic, payload in _timed_records(log, _segment_frames(log, calibration)):
            if topic == "":
                builder.skin_forces(payload, time_ns)
            elif topic == "/exploration/contacts" and payload.get("vertex") not in done:
                continue  # a press cut by a crash or damage: not part of the session's cloud
            else:
                builder.record(topic, payload, time_ns)
            last = max(last, time_ns)
    if builder.offset_ns is not None:
        builder.cloud(cloud, last + builder.offset_ns)


def write_view(
    session: str | os.PathLike[str], output: str | os.PathLike[str] | None = None, *, overwrite: bool = False,
    cloud: np.ndarray | None = None,
) -> ViewResult:  # fmt: skip
    """Write the standard-message file of a session (default ``SESSION/view.mcap``) from its recording.

    A damaged session gives what is readable (:class:`ViewResult` ``damage`` says where each file
    stops). ``cloud`` is the session's tactile cloud when the caller has it (else rebuilt from the
    recorded contacts as the session does). Atomic: the file appears complete or not at all.
    """
    segments = session_segments(session)
    path = Path(output) if output is not None else segments[0].parent / VIEW_NAME
    if any(path.resolve() == s.resolve() for s in segments):
        raise SessionFileError(f"{path}: is the session's own recording; choose another output")
    pending = PendingOutput(path, overwrite=overwrite)
    try:
        recorded = read_recorded_session(Path(session))
        if cloud is None:
            cloud, _, _ = assemble_cloud(list(recorded.contacts.values()), recorded.config)
        with open(pending.temporary, "wb") as handle:
            sink = McapSink(handle)
            builder = ViewBuilder([sink])
            feed_recording(builder, recorded, cloud)
            sink.finish()
    except BaseException:
        pending.discard()
        raise
    written = pending.commit()
    return ViewResult(written, recorded.completed, len(recorded.plan), builder.messages, list(recorded.damage))
