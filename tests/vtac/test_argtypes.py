"""Numeric options are checked by their argparse types: one line naming the option and the value, exit 2, nothing run."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from vtac import argtypes
from vtac.cli import main

BAD_OPTIONS = [
    (["explore", "--seed", "-5", "-o", "S"], "--seed", "-5"),
    (["explore", "--step", "inf", "-o", "S"], "--step", "inf"),
    (["explore", "--beta", "nan", "-o", "S"], "--beta", "nan"),
    (["explore", "--pose", "0.5", "nan", "0", "-o", "S"], "--pose", "nan"),
    (["replay", "S", "--beta", "-1"], "--beta", "-1"),
    (["capture", "--seed", "-5", "-o", "D"], "--seed", "-5"),
    (["capture", "--mesh-scale", "-1", "-o", "D"], "--mesh-scale", "-1"),
    (["capture", "-j", "0", "-o", "D"], "--jobs", "0"),
    (["capture", "--views", "0", "-o", "D"], "--views", "0"),
    (["describe", "--seed", "-5", "c.pcd"], "--seed", "-5"),
    (["describe", "--viewpoint", "nan", "0", "0", "c.pcd"], "--viewpoint", "nan"),
    (["describe", "--shot-radius", "0", "c.pcd"], "--shot-radius", "0"),
    (["equalize", "a.pcd", "b.pcd", "--leaf", "-0.1"], "--leaf", "-0.1"),
    (["skin", "sim", "--seed", "-5"], "--seed", "-5"),
    (["skin", "sim", "--rate", "-5"], "--rate", "-5"),
    (["skin", "sim", "--rate", "1000000"], "--rate", "1000000"),
    (["skin", "sim", "--noise", "-1"], "--noise", "-1"),
    (["skin", "monitor", "--serial", "loop://", "--timeout", "0"], "--timeout", "0"),
    (["calibrate", "record-force", "--seed", "-5", "-o", "r.npz"], "--seed", "-5"),
    (["calibrate", "record-force", "--dead-modules", "36", "-o", "r.npz"], "--dead-modules", "36"),
    (["calibrate", "geometry", "--seed", "-5", "-o", "g.json"], "--seed", "-5"),
    (["calibrate", "geometry", "--iterations", "-1", "-o", "g.json"], "--iterations", "-1"),
    (["calibrate", "geometry", "--max-offset-mm", "-1", "-o", "g.json"], "--max-offset-mm", "-1"),
    (["calibrate", "tare", "--seed", "-5"], "--seed", "-5"),
    (["calibrate", "tare", "--frames", "0"], "--frames", "0"),
    (["calibrate", "tare", "--load-n", "1e9"], "--load-n", "1e9"),
    (["calibrate", "tare", "--load-n", "-5"], "--load-n", "-5"),
    (["calibrate", "tare", "--load-n", "nan"], "--load-n", "nan"),
    (["train", "--source", "S", "-o", "m.npz", "--workers", "0"], "--workers", "0"),
    (["train", "--source", "S", "-o", "m.npz", "--dimension", "-3"], "--dimension", "-3"),
    (["evaluate", "--source", "S", "--seed", "-1"], "--seed", "-1"),
    (["demo", "--seed", "x"], "--seed", "x"),
]


@pytest.mark.parametrize(("argv", "option", "value"), BAD_OPTIONS, ids=[" ".join(a[0]) for a in BAD_OPTIONS])
def test_bad_numeric_option_is_one_line_exit_2(
    argv: list[str], option: str, value: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    command = " ".join(argv[:2]) if argv[0] in ("skin", "calibrate") else argv[0]
    assert lines[0].startswith(f"vtac {command}"), lines[0]
    assert option in lines[0] and repr(value) in lines[0]
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # refused before anything ran or was written


def test_types_accept_the_range_and_refuse_outside() -> None:
    rate = argtypes.integer(1, 2000, "Hz")
    assert rate("1") == 1 and rate("2000") == 2000
    for text in ("0", "2001", "1.5", "x"):
        with pytest.raises(argparse.ArgumentTypeError):
            rate(text)
    assert argtypes.positive("1e-9") == 1e-9
    for text in ("0", "-1", "inf", "-inf", "nan", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            argtypes.positive(text)
    assert argtypes.non_negative("0") == 0.0
    assert argtypes.seed("0") == 0 and argtypes.seed(str(2**70)) == 2**70  # numpy takes any non-negative seed
    with pytest.raises(argparse.ArgumentTypeError, match="must be >= 0"):
        argtypes.seed("-5")


def test_parser_constants_match_the_libraries() -> None:
    from calibration.tare import TareConfig
    from drivers.skin.base import N_MODULES
    from drivers.skin.optics import FULL_SCALE_NORMAL_N
    from vtac.commands import calibrate

    assert calibrate.FULL_SCALE_NORMAL_N == FULL_SCALE_NORMAL_N
    assert calibrate.MIN_TARE_FRAMES == TareConfig().min_frames
    assert calibrate.N_MODULES == N_MODULES


def test_the_rate_range_is_the_skin_configs() -> None:
    from drivers.errors import ConfigError
    from drivers.skin.config import SkinConfig
    from vtac.commands.skin import RATE_HZ

    for rate in (1, 2000):
        assert RATE_HZ(str(rate)) == SkinConfig(type="serial", url="loop://", rate_hz=rate).rate_hz
    for rate in (0, 2001):
        with pytest.raises(argparse.ArgumentTypeError):
            RATE_HZ(str(rate))
        with pytest.raises(ConfigError):
            SkinConfig(type="serial", url="loop://", rate_hz=rate)
