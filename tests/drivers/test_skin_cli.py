"""``vtac skin`` commands, run in-process through the real CLI entry point."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.skin import SkinConfig, make_skin
from vtac.cli import main

_channels = itertools.count()


def channel() -> str:
    return f"cli-skin-{os.getpid()}-{next(_channels)}"


def test_monitor_json_summary_on_simulated_can(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["skin", "monitor", "--can-channel", channel(), "--sim", "--seconds", "0.5", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames"] > 10
    assert {"frames", "rate", "crc_errors", "gaps", "resyncs"} <= set(summary)
    assert summary["crc_errors"] == summary["gaps"] == 0


def test_record_then_replay(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "skin.log"
    assert main(["skin", "record", "--can-channel", channel(), "--sim", "--seconds", "0.5", "-o", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    with make_skin(SkinConfig(type="replay", path=str(out))) as replay:
        frames = list(replay.frames())
    assert len(frames) >= summary["frames"] > 10


def test_monitor_heatmap_over_a_simulated_pty(tmp_path: Path) -> None:
    sim = subprocess.Popen([sys.executable, "-m", "vtac", "skin", "sim", "--pty", "--seconds", "20"],
                           stdout=subprocess.PIPE, text=True)
    try:
        assert sim.stdout is not None
        first = sim.stdout.readline()
        path = first.split(" on ")[1].split()[0]
        result = subprocess.run([sys.executable, "-m", "vtac", "skin", "monitor", "--serial", path, "--seconds", "1"],
                                capture_output=True, text=True, timeout=60)
    finally:
        sim.terminate()
        sim.wait(10)
    assert result.returncode == 0, result.stderr
    assert "frames/s" in result.stdout and "crc errors 0" in result.stdout


def test_bad_input_is_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["skin", "monitor", "--can-channel", "x"]) == 2
    assert "--can-interface" in capsys.readouterr().err
    assert main(["skin", "record", "--can-channel", channel(), "--sim", "-o", str(tmp_path / "x.vtskin")]) == 2
    assert main(["skin", "monitor", "--serial", str(tmp_path / "no-such-tty"), "--seconds", "0.1"]) == 2


def test_monitor_of_only_corrupted_frames_fails(capsys: pytest.CaptureFixture[str]) -> None:
    from drivers.sim.skin import SimulatedSkin

    with SimulatedSkin(seed=3) as device:
        device.corrupt_next(10**9)  # every frame from now on has a flipped bit
        path = device.start_pty()
        assert main(["skin", "monitor", "--serial", path, "--seconds", "0.5", "--json"]) == 2
    captured = capsys.readouterr()
    summary = json.loads(captured.out.strip().splitlines()[-1])
    assert summary["frames"] == 0 and summary["crc_errors"] > 10
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vtac skin: error: ")
    assert path in lines[0] and "no valid frame" in lines[0] and "CRC errors" in lines[0]


def test_record_to_a_file_the_can_recorder_cannot_write_is_refused_first(tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x.pcd"
    assert main(["skin", "record", "--can-channel", channel(), "--sim", "--seconds", "0.5", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and ".log" in err[0]
    assert not out.exists()


@pytest.mark.parametrize(("argv", "fragment"), [
    (["skin", "sim", "--can-channel", "x", "--can-interface", "nosuch", "--seconds", "0.1"], "cannot open CAN nosuch:x"),
    (["skin", "sim", "--pty", "--rate", "2000", "--seconds", "0.1"], "serial link carries"),
    (["skin", "sim", "--can-channel", "x", "--rate", "2000", "--seconds", "0.1"], "CAN bus carries"),
])
def test_sim_that_cannot_start_is_one_line(argv: list[str], fragment: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0], err
