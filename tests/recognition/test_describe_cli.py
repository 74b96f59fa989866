"""``vtac describe`` and ``vtac equalize`` through the real command line entry point."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from recognition.clouds import load_points, write_cloud
from recognition.descriptors import CLUE, ESF, SHOT
from recognition.equalize import equalize
from vtac.cli import main

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "pcl"


def _json_lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def test_describe_json_one_line_per_cloud(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a, b = FIXTURES / "tac_box.xyz", FIXTURES / "tac_roof.xyz"
    assert main(["describe", str(a), str(b), "--descriptor", "esf", "--seed", "3", "--json"]) == 0
    lines = _json_lines(capsys.readouterr().out)
    assert [line["path"] for line in lines] == [str(a), str(b)]
    assert all(line["descriptor"] == "esf" for line in lines)
    expected = ESF(seed=3).compute(equalize(load_points(a)))
    np.testing.assert_allclose(lines[0]["values"], expected)


def test_describe_options_reach_the_descriptor(capsys: pytest.CaptureFixture[str]) -> None:
    cloud = FIXTURES / "cam_sphere.xyz"
    args = ["describe", str(cloud), "-d", "shot", "--no-equalize", "--shot-radius", "0.08", "--normal-radius", "0.015",
            "--normal-orientation", "viewpoint", "--viewpoint", "0", "0", "0", "--json"]  # fmt: skip
    assert main(args) == 0
    (line,) = _json_lines(capsys.readouterr().out)
    shot = SHOT(shot_radius=0.08, normal_radius=0.015, normal_orientation="viewpoint").compute(load_points(cloud))
    np.testing.assert_allclose(line["values"], shot)
    assert len(line["values"]) == 352


def test_describe_defaults_to_equalized_clue(capsys: pytest.CaptureFixture[str]) -> None:
    cloud = FIXTURES / "tac_small.xyz"
    assert main(["describe", str(cloud), "--json"]) == 0
    (line,) = _json_lines(capsys.readouterr().out)
    assert line["descriptor"] == "clue"
    np.testing.assert_allclose(line["values"], CLUE().compute(equalize(load_points(cloud))))


def test_describe_human_output(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["describe", str(FIXTURES / "tac_stick.xyz"), "-d", "fpfh"]) == 0
    assert "fpfh (33)" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["-d", "esf", "--shot-radius", "0.1"], "does not apply"),
        (["-d", "si", "--seed", "2"], "does not apply"),
    ],
)
def test_describe_rejects_options_that_do_not_apply(args: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["describe", str(FIXTURES / "tac_box.xyz"), *args]) == 2
    assert message in capsys.readouterr().err


def test_describe_bad_cloud_is_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    line = write_cloud(tmp_path / "line.xyz", np.outer(np.linspace(0, 0.1, 30), [1.0, 0.0, 0.0]))
    assert main(["describe", str(line), "--no-equalize", "-d", "esf"]) == 2
    err = capsys.readouterr().err
    assert "collinear" in err and len(err.strip().splitlines()) == 1
    assert main(["describe", str(tmp_path / "missing.xyz")]) == 2


def test_equalize_writes_the_equalized_cloud(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    source = FIXTURES / "tac_cylinder.xyz"
    out = tmp_path / "eq.npy"
    assert main(["equalize", str(source), str(out), "--leaf", "0.004", "--upsampling-radius", "0.004"]) == 0
    assert "->" in capsys.readouterr().out
    np.testing.assert_allclose(np.load(out), equalize(load_points(source), leaf=0.004, upsampling_radius=0.004))


def test_equalize_bad_parameter_is_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["equalize", str(FIXTURES / "tac_box.xyz"), str(tmp_path / "o.xyz"), "--leaf", "-1"]) == 2
    assert "leaf" in capsys.readouterr().err
