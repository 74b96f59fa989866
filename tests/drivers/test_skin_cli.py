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
