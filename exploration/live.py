"""Live views of a running session: the standard messages of ``view.mcap``, served as they happen.

``--live foxglove[:PORT]`` (or ``foxglove:HOST:PORT``) serves a Foxglove WebSocket (Foxglove SDK)
with every channel of :data:`exploration.viewlog.TOPICS`, ROS 2 schemas and CDR as in the file;
``--live rerun[:TARGET]`` streams to a Rerun viewer (TARGET a gRPC URL, default the local viewer)
or saves a ``.rrd`` file (TARGET ending ``.rrd``); it needs the optional extra ``vtac[rerun]``.

:class:`LiveStandard` is what :func:`exploration.session.run_session` feeds (``live=``): every
record of the session file and every skin frame, through the same
:class:`~exploration.viewlog.ViewBuilder` that writes ``view.mcap``. A failing live view never
fails the session: its errors are counted and logged once.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from exploration import rosmsgs
from exploration.errors import ConfigError
from exploration.rosmsgs import Standard
from exploration.viewlog import TOPICS, Sink, ViewBuilder

log = logging.getLogger(__name__)

DEFAULT_FOXGLOVE_PORT = 8765  # Foxglove's default WebSocket port
# Messages buffered per client before the server drops the oldest: 30 s of 200 Hz skin frames, so a
# client that stalls for a moment (a browser tab redrawing) loses nothing.
FOXGLOVE_BACKLOG = 6000


@dataclass(frozen=True)
class LiveSpec:
    kind: str  # "foxglove" or "rerun"
    host: str = "127.0.0.1"
    port: int = DEFAULT_FOXGLOVE_PORT
    target: str | None = None  # rerun: gRPC URL or .rrd path


def parse_live(spec: str) -> LiveSpec:
    """``foxglove``, ``foxglove:PORT``, ``foxglove:HOST:PORT``, ``rerun``, ``rerun:URL`` or ``rerun:FILE.rrd``."""
    kind, _, rest = spec.partition(":")
    if kind == "foxglove":
        host, _, port = rest.rpartition(":")
        if not rest:
            return LiveSpec("foxglove")
        if port.isdigit() and int(port) < 65536:
            return LiveSpec("foxglove", host or "127.0.0.1", int(port))
    elif kind == "rerun":
        return LiveSpec("rerun", target=rest or None)
    raise ConfigError(f"live view {spec!r}: expected foxglove[:PORT], foxglove:HOST:PORT, rerun, rerun:URL or rerun:FILE.rrd")


class FoxgloveSink:
    """A Foxglove WebSocket server with every standard channel advertised from the start."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_FOXGLOVE_PORT) -> None:
        import foxglove

        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name="vtac", host=host, port=port, context=self.context, message_backlog_size=FOXGLOVE_BACKLOG
            )
        except Exception as exc:  # the SDK raises its own error types for a port in use or a bad host
            raise ConfigError(f"live view: cannot serve a Foxglove WebSocket on {host}:{port} ({exc})") from None
        self.host = host
        self.channels = {
            topic: foxglove.Channel(
                topic,
                schema=foxglove.Schema(name=typename, encoding="ros2msg", data=rosmsgs.msgdef(typename).encode()),
                message_encoding="cdr",
                context=self.context,
            )
            for topic, typename in TOPICS.items()
        }
        self.sent: Counter[str] = Counter()

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def subscribed(self) -> bool:
        """Whether a client subscribes to every channel."""
        return all(channel.has_sinks() for channel in self.channels.values())

    def emit(self, message: Standard) -> None:
        self.channels[message.topic].log(message.cdr(), log_time=message.log_time_ns)
        self.sent[message.topic] += 1

    def close(self) -> None:
        self.server.stop()


class RerunSink:
    """The standard messages as Rerun archetypes, on a timeline ``wall_time`` (the messages' log times)."""

    def __init__(self, target: str | None = None) -> None:
        try:
            import rerun as rr
        except ImportError:
            raise ConfigError("--live rerun needs the Rerun SDK: pip install 'vtac[rerun]'") from None
        self._rr = rr
        self.stream = rr.RecordingStream("vtac")
        if target is not None and target.endswith(".rrd"):
            self.stream.save(target)
        elif target is not None:
            self.stream.connect_grpc(target)
        else:
            self.stream.connect_grpc()
        self.stream.log("base", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def emit(self, message: Standard) -> None:
        rr, stream, msg = self._rr, self.stream, message.message
        stream.set_time("wall_time", timestamp=np.datetime64(message.log_time_ns, "ns"))
        if message.typename == rosmsgs.TF_MESSAGE:
            for transform in msg.transforms:
                t, q = transform.transform.translation, transform.transform.rotation
                path = "base/flange" if transform.child_frame_id == rosmsgs.FLANGE else "base/flange/skin"
                stream.log(path, rr.Transform3D(translation=[t.x, t.y, t.z], quaternion=rr.Quaternion(xyzw=[q.x, q.y, q.z, q.w])),
                           static=message.topic == "/tf_static")  # fmt: skip
        elif message.typename == rosmsgs.POINT_CLOUD2:
            points = _xyz(msg)
            radius = 0.002 if message.topic == "/exploration/cloud" else 0.003
            stream.log("base" + message.topic, rr.Points3D(points, radii=radius))
        elif message.typename == rosmsgs.IMAGE:
            pixels = message.cdr()[-36 * 4 :]  # the image's data ends its CDR
            grid = np.frombuffer(pixels, dtype="<f4").reshape(6, 6)
            stream.log("skin/forces", rr.Tensor(grid, dim_names=["row", "col"]))
        elif message.typename == rosmsgs.WRENCH_STAMPED:
            f, tau = msg.wrench.force, msg.wrench.torque
            for name, value in zip(("fx", "fy", "fz", "tx", "ty", "tz"), (f.x, f.y, f.z, tau.x, tau.y, tau.z), strict=True):
                stream.log(f"arm/wrench/{name}", rr.Scalars(value))
        elif message.typename == rosmsgs.MARKER_ARRAY:
            if msg.markers:
                centres = [[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in msg.markers]
                colours = [[m.color.r, m.color.g, m.color.b, m.color.a] for m in msg.markers]
                namespace = msg.markers[0].ns
                stream.log(f"base/vertices/{namespace}/{msg.markers[0].id}" if namespace == "done" else "base/vertices/plan",
                           rr.Points3D(centres, colors=colours, radii=msg.markers[0].scale.x / 2))  # fmt: skip

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()


def _xyz(cloud: Any) -> np.ndarray:
    """(N, 3) float32 x, y, z of a PointCloud2 this package wrote (float32 fields, little endian)."""
    offsets = {f.name: f.offset for f in cloud.fields}
    data = np.frombuffer(bytes(cloud.data), dtype=np.uint8).reshape(cloud.width * cloud.height, cloud.point_step)
    return np.column_stack([data[:, offsets[a] : offsets[a] + 4].copy().view("<f4").ravel() for a in "xyz"])


class LiveStandard:
    """The session's live feed: records and frames in, standard messages out to the live sinks.

    Thread-safe: records arrive on the writing threads, frames on the skin's reader thread.
    """

    def __init__(self, sinks: list[Any]) -> None:
        self.sinks = sinks
        self.builder = ViewBuilder(sinks)
        self.errors = 0
        self._lock = threading.Lock()

    def _guarded(self, call: Any, *args: Any) -> None:
        with self._lock:
            try:
                call(*args)
            except Exception:
                self.errors += 1
                if self.errors == 1:
                    log.exception("live view failed (the session goes on; later failures are counted only)")

    def record(self, topic: str, payload: dict[str, Any], log_time_ns: int) -> None:
        if topic != "/skin/raw":  # the frames come decoded, from the skin
            self._guarded(self.builder.record, topic, payload, log_time_ns)

    def frame(self, frame: Any) -> None:
        if frame.forces is not None:
            self._guarded(self.builder.skin_forces, frame.forces, frame.host_time_ns)

    def cloud(self, points: np.ndarray) -> None:
        self._guarded(self.builder.cloud, points, time.time_ns())

    def close(self) -> None:
        for sink in self.sinks:
            close = getattr(sink, "close", None)
            if close is not None:
                close()

    def __enter__(self) -> LiveStandard:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_live(spec: str) -> tuple[LiveStandard, str]:
    """The live view ``spec`` names, started, and a line saying where to look at it."""
    parsed = parse_live(spec)
    sink: Sink
    if parsed.kind == "foxglove":
        foxglove_sink = FoxgloveSink(parsed.host, parsed.port)
        return LiveStandard([foxglove_sink]), f"live view: Foxglove WebSocket {foxglove_sink.url} (Open connection in Foxglove)"
    sink = RerunSink(parsed.target)
    where = parsed.target or "the local Rerun viewer"
    return LiveStandard([sink]), f"live view: Rerun, {where}"
