"""SIGTERM during ``vtac explore`` is handled as Ctrl-C: arm retracted, session closed and resumable, cloud written."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from exploration.errors import SessionFileError
from exploration.recording_reader import read_session_file
from exploration.recording_schema import VERTEX_DONE
from exploration.sessiondir import read_recorded_session
from recognition.clouds import load_points
from vtac.cli import main

EXPLORE = ["explore", "--object", "hairpin", "--pose", "0.55", "0.0", "0.2", "--step", "0.03", "--seed", "2", "--json"]


def _vertices_done(path: Path) -> int:
    try:
        return len(read_session_file(path).topic(VERTEX_DONE))
    except SessionFileError:  # not created yet, or nothing written
        return 0


def test_sigterm_to_the_process_group_retracts_closes_and_leaves_a_resumable_session(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "session"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    # Its own process group, as a service manager runs it: SIGTERM reaches the host and the simulated devices.
    child = subprocess.Popen(
        [sys.executable, "-m", "vtac", *EXPLORE, "-o", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60.0
        while _vertices_done(out / "session.mcap") < 2 and child.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert child.poll() is None, "the session ended before it could be terminated"
        os.killpg(child.pid, signal.SIGTERM)
        time.sleep(0.05)
        try:
            os.killpg(child.pid, signal.SIGTERM)  # a second one while retracting is ignored
        except ProcessLookupError:
            pass
        stdout, stderr = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == 143, stderr
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vtac explore: aborted at vertex ")
    assert "terminated (SIGTERM)" in lines[0] and "arm retracted" in lines[0] and "--resume" in lines[0]
    summary = json.loads(stdout)
    assert summary["abort"]["reason"] == "terminated" and 2 <= summary["completed"] < summary["vertices"]
    assert len(load_points(out / "cloud.pcd")) == summary["points"] > 0  # the cloud of what was done
    log = read_session_file(out / "session.mcap")
    assert log.complete and log.damage is None  # closed with its summary and footer
    events = log.topic("/exploration/event")
    assert events[-1]["kind"] == "abort" and events[-1]["reason"] == "terminated"
    assert read_recorded_session(out).completed == summary["completed"]

    assert main(["explore", "--resume", str(out), "--json"]) == 0
    resumed = json.loads(capsys.readouterr().out)
    assert resumed["completed"] == resumed["vertices"] and resumed["aborts"] == 1
