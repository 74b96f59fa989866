from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from exploration.errors import SessionFileError
from exploration.recording import SessionWriter, next_segment_path, session_segments
from exploration.recording_reader import read_session_file

START = {"format_version": 1, "segment": 0, "first_vertex": 0, "config": {}, "plan": {}}


def test_round_trip_is_bit_exact_and_in_file_order(tmp_path: Path) -> None:
    path = tmp_path / "session.mcap"
    with SessionWriter(path) as writer:
        writer.write("/session/config", START)
        writer.write_raw_skin(b"\x00\x01\xff", host_time_ns=20, transport="serial")
        writer.write("/exploration/vertex_done", {"vertex": 0, "contacts": 2, "x": 0.1 + 0.2}, log_time_ns=10)
    log = read_session_file(path)
    assert log.complete and not log.truncated_tail
    assert [m.topic for m in log.messages] == ["/session/config", "/skin/raw", "/exploration/vertex_done"]
    assert log.first("/exploration/vertex_done")["x"] == 0.1 + 0.2  # float64 bit for bit
    assert log.first("/skin/raw")["data"] == "AAH/"


def test_file_without_summary_is_read_up_to_the_last_whole_record(tmp_path: Path) -> None:
    path = tmp_path / "session.mcap"
    with SessionWriter(path) as writer:
        writer.write("/session/config", START)
        for vertex in range(20):
            writer.write("/exploration/vertex_done", {"vertex": vertex, "contacts": vertex})
    data = path.read_bytes()
    counts = []
    # Cuts before the trailing 8-byte magic: a file cut inside the magic still holds its whole footer.
    for cut in range(len(data) // 2, len(data) - 8, 37):
        cut_path = tmp_path / f"cut{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        log = read_session_file(cut_path)
        assert not log.complete
        vertices = [p["vertex"] for p in log.topic("/exploration/vertex_done")]
        assert vertices == list(range(len(vertices)))  # a prefix, nothing invented
        counts.append(len(vertices))
    assert counts == sorted(counts) and counts[-1] == 20


def test_never_overwrites_and_rejects_non_sessions(tmp_path: Path) -> None:
    path = tmp_path / "session.mcap"
    SessionWriter(path).close()
    with pytest.raises(SessionFileError, match="exists"):
        SessionWriter(path)
    with pytest.raises(SessionFileError, match="not an exploration session"):
        read_session_file(path)
    other = tmp_path / "x.mcap"
    other.write_bytes(b"hello world, not mcap")
    with pytest.raises(SessionFileError, match="not an MCAP"):
        read_session_file(other)


def test_segments_are_ordered(tmp_path: Path) -> None:
    for name in ["session.mcap", "session.resume-2.mcap", "session.resume-10.mcap", "session.resume-1.mcap"]:
        (tmp_path / name).write_bytes(b"")
    names = [p.name for p in session_segments(tmp_path)]
    assert names == ["session.mcap", "session.resume-1.mcap", "session.resume-2.mcap", "session.resume-10.mcap"]
    assert [p.name for p in session_segments(tmp_path / "session.resume-1.mcap")] == names
    assert next_segment_path(tmp_path).name == "session.resume-4.mcap"


CHILD = textwrap.dedent(
    """
    import sys, time, threading
    from exploration.recording import SessionWriter
    writer = SessionWriter(sys.argv[1])
    writer.write("/session/config", {"format_version": 1, "segment": 0, "first_vertex": 0, "config": {}, "plan": {}})
    def raw():  # a second writer thread, like the skin driver's raw-chunk hook
        n = 0
        while True:
            writer.write_raw_skin(n.to_bytes(4, "little"), time.monotonic_ns(), "serial")
            n += 1
            time.sleep(0.0005)
    threading.Thread(target=raw, daemon=True).start()
    n = 0
    while True:
        writer.write("/arm/state", {"time_s": n * 0.001, "T_base_ee": [[1, 0, 0, 0]] * 4, "wrench": [0.0] * 6,
                                    "T_base_ee_commanded": [[1, 0, 0, 0]] * 4, "host_time_ns": time.monotonic_ns()})
        if n == 300:
            print("running", flush=True)
        n += 1
        time.sleep(0.0005)
    """
)


def test_kill_9_mid_recording_loses_at_most_100_ms(tmp_path: Path) -> None:
    path = tmp_path / "session.mcap"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "running"  # blocks until the child is recording
        killed_at = time.monotonic_ns()
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL
    log = read_session_file(path)
    assert not log.complete
    states = log.topic("/arm/state")
    raw = log.topic("/skin/raw")
    assert len(states) > 100 and len(raw) > 100
    # Nothing missing in the middle: the states are consecutive from the first.
    assert [round(s["time_s"] * 1000) for s in states] == list(range(len(states)))
    assert [int.from_bytes(__import__("base64").b64decode(r["data"]), "little") for r in raw] == list(range(len(raw)))
    lost_s = (killed_at - max(states[-1]["host_time_ns"], raw[-1]["host_time_ns"])) / 1e9
    assert lost_s <= 0.100, f"{lost_s * 1000:.1f} ms of data lost"


def test_raw_chunks_of_both_transports_round_trip() -> None:
    import can

    from exploration.replay import decode_raw_chunk, encode_raw_chunk

    transport, text = encode_raw_chunk(b"\x01\x02\x00")
    assert transport == "serial" and decode_raw_chunk(transport, text, 5) == b"\x01\x02\x00"
    message = can.Message(arbitration_id=0x123, data=bytes(range(8)), is_extended_id=False)
    transport, text = encode_raw_chunk(message)
    back = decode_raw_chunk(transport, text, 2_000_000_000)
    assert transport == "can" and back.arbitration_id == 0x123 and bytes(back.data) == bytes(range(8))
    assert not back.is_extended_id and not back.is_error_frame and back.timestamp == 2.0
    error = can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, is_error_frame=True, data=b"")
    back = decode_raw_chunk(*encode_raw_chunk(error), 0)
    assert back.is_extended_id and back.is_error_frame and back.arbitration_id == 0x1ABCDEF
