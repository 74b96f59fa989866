"""view.mcap, ``vtac export`` and the live Foxglove view, read with the MCAP project's readers and a WebSocket client."""

from __future__ import annotations

import json
import shutil
import struct
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from exploration.sessiondir import SessionResult
from exploration.viewlog import TOPICS
from tests.exploration.conftest import run_simulated, session_config
from vtac.cli import main

# 2020-01-01 in ns: a wall-clock log time is after it, a monotonic one (seconds since boot) is not.
_WALL_CLOCK_FLOOR_NS = 1_577_836_800 * 10**9


def _decoded(path: Path) -> tuple[Any, dict[str, list[tuple[int, Any]]]]:
    """The file's summary and every message decoded by mcap-ros2-support, per topic: (log time, message)."""
    messages: dict[str, list[tuple[int, Any]]] = {}
    with open(path, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            messages.setdefault(channel.topic, []).append((message.log_time, decoded))
    return summary, messages


def _xyz(cloud: Any) -> np.ndarray:
    """x, y, z of a PointCloud2 from its own field table (whatever the layout)."""
    fields = {f.name: f for f in cloud.fields}
    assert all(fields[a].datatype == 7 for a in "xyz"), "x, y, z are FLOAT32"
    rows = np.frombuffer(bytes(cloud.data), dtype=np.uint8).reshape(cloud.width * cloud.height, cloud.point_step)
    return np.column_stack([rows[:, fields[a].offset : fields[a].offset + 4].copy().view("<f4").ravel() for a in "xyz"])


def _pcd_points(path: Path) -> np.ndarray:
    import open3d as o3d

    return np.asarray(o3d.io.read_point_cloud(str(path)).points, dtype=np.float32)


def test_a_session_leaves_an_indexed_view_whose_cloud_is_its_pcd(explored: dict[str, SessionResult]) -> None:
    result = explored["hairpin"]
    view = result.session.parent / "view.mcap"
    summary, messages = _decoded(view)
    assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
    assert {c.topic for c in summary.channels.values()} == set(TOPICS)
    assert {s.name for s in summary.schemas.values()} == set(TOPICS.values())
    assert all(s.encoding == "ros2msg" for s in summary.schemas.values())
    assert all(c.message_encoding == "cdr" for c in summary.channels.values())
    assert set(messages) == set(TOPICS), "every channel carries messages"

    (_, cloud), = messages["/exploration/cloud"]
    assert cloud.header.frame_id == "base"
    np.testing.assert_array_equal(_xyz(cloud), _pcd_points(result.cloud))

    # The contacts of every press, together, are the session's contacts.npz (table points included).
    contacts = np.load(result.contacts_file)
    pressed = np.vstack([_xyz(c) for _, c in messages["/exploration/contacts"]])
    np.testing.assert_array_equal(pressed, contacts["points"].astype(np.float32))
    assert len(messages["/exploration/contacts"]) == result.completed

    # Wall-clock times, header stamps equal to log times, in a span as long as the session.
    times = [t for topic in messages.values() for t, _ in topic]
    assert min(times) > _WALL_CLOCK_FLOOR_NS
    assert (max(times) - min(times)) / 1e9 < result.duration_s + 1.0
    for t, image in messages["/skin/forces"][:5]:
        assert image.header.stamp.sec * 10**9 + image.header.stamp.nanosec == t
        assert (image.height, image.width, image.encoding) == (6, 6, "32FC1")

    # The transforms chain base -> flange -> skin; the last flange pose is the last contact's pose.
    (_, static), = messages["/tf_static"]
    assert [(t.header.frame_id, t.child_frame_id) for t in static.transforms] == [("flange", "skin")]
    assert {(t.header.frame_id, t.child_frame_id) for _, m in messages["/tf"] for t in m.transforms} == {("base", "flange")}
    poses = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in messages["/arm/pose"]])
    first_press = np.asarray(contacts["points"][0])
    assert np.min(np.linalg.norm(poses[:, :2] - first_press[:2], axis=1)) < 0.05  # a flange pose above the first contact

    # One grey marker per planned vertex, then one per completed vertex.
    planned = messages["/exploration/vertices"][0][1].markers
    done = [m for _, a in messages["/exploration/vertices"][1:] for m in a.markers]
    assert len(planned) == result.vertices and [m.id for m in done] == list(range(result.completed))


def test_export_rebuilds_the_view_of_a_session_without_one(
    explored: dict[str, SessionResult], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    result = explored["allen_key"]
    old = tmp_path / "old"
    old.mkdir()
    shutil.copy(result.session, old / "session.mcap")  # a session as recorded before view.mcap existed
    out = tmp_path / "exported.mcap"
    assert main(["export", str(old), "-o", str(out), "--json"]) == 0
    exported = json.loads(capsys.readouterr().out)
    assert exported["completed"] == exported["vertices"] == result.vertices
    _, again = _decoded(out)
    _, original = _decoded(result.session.parent / "view.mcap")
    assert {t: len(m) for t, m in again.items()} == {t: len(m) for t, m in original.items()}
    np.testing.assert_array_equal(_xyz(again["/exploration/cloud"][0][1]), _pcd_points(result.cloud))

    # An existing output is refused without --force, and left as it was.
    before = out.read_bytes()
    assert main(["export", str(old), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exists" in err and "--force" in err
    assert out.read_bytes() == before
    assert main(["export", str(old), "-o", str(old / "session.mcap"), "--force"]) == 2
    assert "own recording" in capsys.readouterr().err
    assert main(["export", str(old), "-o", str(tmp_path / "view.txt")]) == 2


def test_export_of_a_truncated_session_exports_what_is_readable_and_says_where_it_stopped(
    explored: dict[str, SessionResult], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    result = explored["hairpin"]
    cut = tmp_path / "cut"
    cut.mkdir()
    data = result.session.read_bytes()
    (cut / "session.mcap").write_bytes(data[: len(data) // 2])
    out = tmp_path / "cut.mcap"
    assert main(["export", str(cut), "-o", str(out)]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "truncated at byte" in err and "exported" in err
    kept = int(err.split("exported ")[1].split(" of")[0])
    assert 0 < kept < result.vertices
    _, messages = _decoded(out)
    assert len(messages["/exploration/contacts"]) == kept
    contacts = np.load(result.contacts_file)
    in_kept = contacts["vertices"] < kept
    cloud = _xyz(messages["/exploration/cloud"][0][1])
    assert len(cloud) == int((in_kept & ~contacts["table"]).sum())


class _FoxgloveClient(threading.Thread):
    """A Foxglove WebSocket client (protocol foxglove.sdk.v1) subscribing to every advertised channel."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.channels: dict[int, dict[str, Any]] = {}
        self.received: Counter[str] = Counter()
        self.first: dict[str, bytes] = {}
        self.stop = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        from websockets.sync.client import connect

        try:
            with connect(self.url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:  # type: ignore[list-item]
                subscriptions: dict[int, str] = {}
                while not self.stop.is_set():
                    try:
                        frame = ws.recv(timeout=0.2)
                    except TimeoutError:
                        continue
                    if isinstance(frame, str):
                        op = json.loads(frame)
                        if op.get("op") == "advertise":
                            new = [c for c in op["channels"] if c["id"] not in self.channels]
                            self.channels.update({c["id"]: c for c in new})
                            wanted = []
                            for c in new:
                                subscriptions[len(subscriptions) + 1] = c["topic"]
                                wanted.append({"id": len(subscriptions), "channelId": c["id"]})
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": wanted}))
                        continue
                    assert frame[0] == 0x01, "message data"
                    (subscription,) = struct.unpack_from("<I", frame, 1)
                    topic = subscriptions[subscription]
                    self.received[topic] += 1
                    self.first.setdefault(topic, bytes(frame[13:]))
        except BaseException as exc:
            self.error = exc


def test_the_live_foxglove_view_delivers_every_channel_and_drops_nothing(tmp_path: Path) -> None:
    from exploration.live import FoxgloveSink, LiveStandard

    sink = FoxgloveSink(port=0)  # any free port
    live = LiveStandard([sink])
    client = _FoxgloveClient(sink.url)
    client.start()
    try:
        deadline = time.monotonic() + 20
        while not sink.subscribed():
            assert time.monotonic() < deadline and client.error is None, f"no subscription ({client.error})"
            time.sleep(0.05)
        # The simulated skin's 150 Hz on a device clock running twice as fast: 300 frames a wall second.
        result = run_simulated(session_config("small_tape"), tmp_path / "s", live=live)
        deadline = time.monotonic() + 20
        while client.received != sink.sent and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        client.stop.set()
        client.join(5)
        live.close()
    assert client.error is None
    assert live.errors == 0
    assert set(sink.sent) == set(TOPICS), "every channel was sent"
    assert client.received == sink.sent, "the client received every message sent"
    frames = sink.sent["/skin/forces"]
    assert frames / result.duration_s > 200, "more than 200 skin frames per second went out"

    # What arrived is the advertised schema's CDR: the cloud decodes (mcap-ros2-support) to the session's cloud.
    channel = next(c for c in client.channels.values() if c["topic"] == "/exploration/cloud")
    advertised = (channel["encoding"], channel["schemaEncoding"], channel["schemaName"])
    assert advertised == ("cdr", "ros2msg", TOPICS["/exploration/cloud"])
    schema = Schema(id=1, name=channel["schemaName"], encoding="ros2msg", data=channel["schema"].encode())
    decoder = DecoderFactory().decoder_for("cdr", schema)
    assert decoder is not None
    np.testing.assert_array_equal(_xyz(decoder(client.first["/exploration/cloud"])), result.cloud_points.astype(np.float32))


def test_live_view_specs_are_checked() -> None:
    from exploration.errors import ConfigError
    from exploration.live import LiveSpec, parse_live

    assert parse_live("foxglove") == LiveSpec("foxglove")
    assert parse_live("foxglove:9000") == LiveSpec("foxglove", port=9000)
    assert parse_live("foxglove:0.0.0.0:9000") == LiveSpec("foxglove", "0.0.0.0", 9000)
    assert parse_live("rerun:out.rrd") == LiveSpec("rerun", target="out.rrd")
    for bad in ("foxglove:port", "foxglove:70000", "rviz"):
        with pytest.raises(ConfigError):
            parse_live(bad)


def _rerun_cli() -> list[str]:
    pytest.importorskip("rerun", reason="the Rerun SDK is the optional extra vtac[rerun]")
    import sys

    return [sys.executable, "-m", "rerun_cli"]


def test_rerun_loads_view_mcap_as_points_transforms_and_an_image(explored: dict[str, SessionResult], tmp_path: Path) -> None:
    import subprocess

    rrd = tmp_path / "view.rrd"
    view = explored["hairpin"].session.parent / "view.mcap"
    subprocess.run([*_rerun_cli(), "mcap", "convert", str(view), "-o", str(rrd)], check=True, capture_output=True)
    printed = subprocess.run([*_rerun_cli(), "rrd", "print", str(rrd)], check=True, capture_output=True, text=True).stdout
    chunks: dict[str, str] = {}
    for line in printed.splitlines():
        if line.startswith("Chunk(") and " - " in line:
            chunks[line.split(" - ")[1]] = chunks.get(line.split(" - ")[1], "") + line
    assert "Points3D:positions" in chunks["/exploration/cloud"]
    assert "Transform3D:translation" in chunks["/tf"] and "Transform3D:translation" in chunks["/tf_static"]
    assert "Image:buffer" in chunks["/skin/forces"] or "DepthImage:buffer" in chunks["/skin/forces"]


def test_the_live_rerun_view_saves_a_recording_rerun_verifies(explored: dict[str, SessionResult], tmp_path: Path) -> None:
    import subprocess

    cli = _rerun_cli()
    from exploration.live import open_live
    from exploration.sessiondir import read_recorded_session
    from exploration.viewlog import feed_recording

    result = explored["small_tape"]
    rrd = tmp_path / "live.rrd"
    live, where = open_live(f"rerun:{rrd}")
    assert str(rrd) in where
    with live:
        feed_recording(live.builder, read_recorded_session(result.session.parent), result.cloud_points)
    assert live.errors == 0
    subprocess.run([*cli, "rrd", "verify", str(rrd)], check=True, capture_output=True)
    printed = subprocess.run([*cli, "rrd", "print", str(rrd)], check=True, capture_output=True, text=True).stdout
    assert "/base/exploration/cloud" in printed and "Points3D:positions" in printed and "Transform3D" in printed


def test_view_mcap_reads_as_a_rosbag2_recording_and_imports_as_its_cloud(
    explored: dict[str, SessionResult], tmp_path: Path
) -> None:
    from drivers.camera.rosbag import bag_topics

    result = explored["allen_key"]
    view = result.session.parent / "view.mcap"
    assert bag_topics(view) == TOPICS  # the rosbags reader, as rosbag2 tools see it
    label = tmp_path / "dataset" / "allen_key"
    assert main(["import", str(view), "--topic", "/exploration/cloud", "-o", str(label)]) == 0
    np.testing.assert_array_equal(_pcd_points(label / "000.pcd"), _pcd_points(result.cloud))


def test_quaternions_match_scipy_everywhere_including_half_turns() -> None:
    from scipy.spatial.transform import Rotation

    from exploration.rosmsgs import quaternion

    rotations = list(Rotation.random(500, random_state=3))
    rotations += [Rotation.from_rotvec(axis * angle) for axis in np.eye(3) for angle in (np.pi, np.pi - 1e-9, 1e-9, 0.0)]
    for rotation in rotations:
        q = np.array(quaternion(rotation.as_matrix()))
        expected = rotation.as_quat()
        assert abs(abs(q @ expected) - 1.0) < 1e-12 and q[3] >= 0


def test_the_force_image_template_gives_the_serialized_message() -> None:
    from exploration import rosmsgs

    rng = np.random.default_rng(0)
    for stamp in (0, 1, 1_797_459_815_720_900_000, (2**31 - 1) * 10**9 + 999_999_999):
        norms = rng.uniform(0, 5, 36)
        assert rosmsgs.force_image_cdr(norms, stamp) == rosmsgs.serialize(rosmsgs.force_image(norms, stamp), rosmsgs.IMAGE)


def test_a_live_view_that_cannot_start_is_refused_before_anything_moves(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import sys

    from exploration.live import FoxgloveSink

    out = tmp_path / "session"
    taken = FoxgloveSink(port=0)
    try:
        assert main(["explore", "--object", "hairpin", "-o", str(out), "--live", f"foxglove:{taken.port}"]) == 2
    finally:
        taken.close()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot serve a Foxglove WebSocket" in err
    monkeypatch.setitem(sys.modules, "rerun", None)  # as without the optional Rerun SDK
    assert main(["explore", "--object", "hairpin", "-o", str(out), "--live", "rerun"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'vtac[rerun]'" in err
    assert not out.exists()
