"""Anytime recognition in sessions: the posterior after every press, the early stop, the active order, replay."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from exploration.anytime import MIN_PRESSES, AnytimeRecognizer, StopRule
from exploration.errors import ConfigError
from exploration.grid import Box, plan_grid
from exploration.recording_schema import RECOGNITION
from exploration.sessiondir import read_recorded_session
from vtac.cli import main

GUARD = Path(__file__).resolve().parents[1] / "fixtures" / "generalization-guard"
Capture = pytest.CaptureFixture[str]


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default pipeline trained on the guard benchmark (shapes-b, a 2 cm grid): calibrated, with an anytime posterior."""
    path = tmp_path_factory.mktemp("model") / "guard.npz"
    assert main(["train", "--source", str(GUARD / "visual"), "--target", str(GUARD / "tactile"), "-o", str(path),
                 "--no-cache", "--quiet"]) == 0
    return path


def _explore(output: Path, model: Path, *extra: str, obj: str = "shapes-b/slim_box") -> tuple[int, dict]:
    import contextlib
    import io

    toml = model.parent / "known-table.toml"
    toml.write_text("[table]\nheight = 0.0\n")  # the cell's table is known (configured)
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = main(["explore", "-o", str(output), "--model", str(model), "--object", obj, "--step", "0.02",
                     "--seed", "3", "--config", str(toml), "--json", *extra])
    return code, json.loads(stdout.getvalue()) if stdout.getvalue().strip() else {}


def test_min_presses_agree_between_the_cli_and_the_library() -> None:
    from recognition.anytime import MIN_PRESSES as LIBRARY
    from vtac.commands.explore import MIN_PRESSES as CLI

    assert CLI == LIBRARY == MIN_PRESSES


def test_stop_rule_refuses_probabilities_outside_zero_one() -> None:
    for bad in (0.0, -0.1, 1.01):
        with pytest.raises(ConfigError, match=r"\(0, 1\]"):
            StopRule(bad)
    assert StopRule(1.0).stop_at == 1.0


def test_the_active_plan_presses_the_same_vertices_coarse_to_fine() -> None:
    box = Box((0.50, -0.04), (0.58, 0.04), 0.02)
    grid, active = plan_grid(box, step=0.01), plan_grid(box, step=0.01, order="active")
    assert sorted(map(tuple, grid.vertices.tolist())) == sorted(map(tuple, active.vertices.tolist()))
    assert (grid.approach_z, grid.lowest_z) == (active.approach_z, active.lowest_z)
    centre = np.array([0.54, 0.0])
    assert np.linalg.norm(active.vertices[0] - centre) < 1e-9  # 9 x 9 vertices: the centre one first
    # The first five presses span the box (its corners); the serpentine's first five are one row.
    assert np.ptp(active.vertices[:5, 1]) == pytest.approx(0.08) and np.ptp(grid.vertices[:5, 1]) == 0.0


def test_explore_stops_early_records_each_posterior_and_replay_reproduces_it(
    model: Path, tmp_path: Path, capsys: Capture
) -> None:
    code, summary = _explore(tmp_path / "s", model, "--stop-at", "0.8", "--strategy", "active")
    assert code == 0
    rec = summary["recognition"]
    assert set(rec) >= {"label", "confidence", "presses", "stopped_early", "unknown"}
    recorded = read_recorded_session(tmp_path / "s")
    records = recorded.logs[0].topic(RECOGNITION)
    assert summary["vertices"] == len(recorded.plan)  # the planned grid, not the presses made
    assert len(records) == summary["completed"] == rec["presses"]  # one posterior per press
    assert [r["presses"] for r in records] == list(range(1, len(records) + 1))
    assert rec["stopped_early"] and summary["completed"] < summary["vertices"] and recorded.stopped_early
    last = records[-1]
    assert last["decided"] and not any(r["decided"] for r in records[:-1])
    assert last["confidence"] >= 0.8 and last["presses"] >= MIN_PRESSES
    assert all(not r["decided"] for r in records if r["presses"] < MIN_PRESSES)
    assert rec["label"] == ("unknown" if last["rejected"] else last["label"])
    assert rec["confidence"] == last["confidence"]
    assert recorded.plan.to_dict() == plan_grid(recorded.plan.box, step=0.02, order="active",
                                                clearance=recorded.config.grid.clearance,
                                                max_depth=recorded.config.press.max_depth,
                                                floor_z=recorded.config.table.height - 0.005).to_dict()
    capsys.readouterr()

    assert main(["replay", str(tmp_path / "s"), "--model", str(model), "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    assert replayed["recognition"]["reproduced"] is True
    assert replayed["recognition"]["label"] == rec["label"] and replayed["recognition"]["presses"] == rec["presses"]


def test_replay_with_another_model_says_the_decision_differs(model: Path, tmp_path: Path, capsys: Capture) -> None:
    code, _ = _explore(tmp_path / "s", model, "--stop-at", "0.8")
    assert code == 0
    other = tmp_path / "other.npz"
    # The same clouds without two of the classes: another library, other posteriors.
    source = tmp_path / "visual"
    source.mkdir()
    for folder in sorted((GUARD / "visual").iterdir())[2:]:
        (source / folder.name).symlink_to(folder)
    assert main(["train", "--source", str(source), "--target", str(GUARD / "tactile"), "-o", str(other),
                 "--no-cache", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["replay", str(tmp_path / "s"), "--model", str(other), "-o", str(tmp_path / "r.pcd")]) == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "differs from the recorded one" in err[0]


def test_without_stop_at_the_whole_grid_is_pressed_and_the_posterior_still_recorded(model: Path, tmp_path: Path) -> None:
    code, summary = _explore(tmp_path / "s", model)
    assert code == 0
    rec = summary["recognition"]
    assert summary["completed"] == summary["vertices"] == rec["presses"] and rec["stopped_early"] is False
    records = read_recorded_session(tmp_path / "s").logs[0].topic(RECOGNITION)
    assert len(records) == summary["vertices"] and not any(r["decided"] for r in records)
    assert "confidence" in rec and "unknown" in rec


def test_stop_at_with_an_uncalibrated_model_exits_2_before_the_arm_moves(model: Path, tmp_path: Path, capsys: Capture) -> None:
    from recognition.model_io import load_model, save_model

    old = load_model(model)
    old.confidence = old.partial_set = None  # a model file from before calibrated scores
    save_model(old, tmp_path / "old.npz")
    code, _ = _explore(tmp_path / "s", tmp_path / "old.npz", "--stop-at", "0.9")
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "retrain it with vtac train" in err[0]
    assert not (tmp_path / "s").exists()
    # The same old file still recognises after a full grid.
    code, summary = _explore(tmp_path / "full", tmp_path / "old.npz")
    assert code == 0 and summary["recognition"]["label"] and "confidence" not in summary["recognition"]


@pytest.mark.parametrize("value", ["0", "1.5", "-1", "nan"])
def test_stop_at_outside_zero_one_exits_2(model: Path, tmp_path: Path, capsys: Capture, value: str) -> None:
    code, _ = _explore(tmp_path / "s", model, "--stop-at", value)
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--stop-at" in err[0]
    assert not (tmp_path / "s").exists()


def test_no_decision_before_the_minimum_of_presses(model: Path, tmp_path: Path) -> None:
    from recognition.model_io import load_model

    code, _ = _explore(tmp_path / "s", model)
    assert code == 0
    recorded = read_recorded_session(tmp_path / "s")
    # A rule that any posterior satisfies: it must still wait for min_presses.
    anytime = AnytimeRecognizer(load_model(model), recorded.config, StopRule(1e-9, min_presses=5))
    so_far: dict = {}
    decided_at = None
    for vertex in range(len(recorded.plan)):
        so_far[vertex] = recorded.contacts[vertex]
        posterior = anytime.update(so_far, vertex, len(recorded.plan))
        if posterior.decided:
            decided_at = posterior.presses
            break
    assert decided_at == 5


def test_evaluate_anytime_replays_sessions_in_both_orders(model: Path, tmp_path: Path, capsys: Capture) -> None:
    sessions = tmp_path / "sessions"
    for obj in ("slim_box", "post"):
        code, _ = _explore(sessions / obj / "1", model, obj=f"shapes-b/{obj}")
        assert code == 0
    capsys.readouterr()
    report = tmp_path / "report"
    argv = ["evaluate", "--anytime", str(sessions), "--model", str(model), "--stop-at", "0.8", "--report", str(report)]
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["sessions"] == 2 and out["rule"] == {"stop_at": 0.8, "min_presses": MIN_PRESSES}
    for strategy in ("grid", "active"):
        curve = out["strategies"][strategy]
        assert curve["n"] == 2 and {s["truth"] for s in curve["sessions"]} == {"slim_box", "post"}  # from the layout
        planned = max(s["planned"] for s in curve["sessions"])
        assert curve["presses"] == list(range(1, planned + 1))
        assert all(0.0 <= a <= 1.0 for a in curve["accuracy"])
        # Once every grid is done the curve is the full grid's accuracy.
        assert curve["accuracy"][-1] == curve["full_grid_accuracy"]
        assert all(s["presses"] <= s["planned"] for s in curve["sessions"])
        assert curve["robot_seconds_saved"] >= 0.0
    assert (report / "anytime.json").is_file() and (report / "anytime.png").read_bytes()[:4] == b"\x89PNG"
    before = (report / "anytime.json").read_bytes()
    assert main(argv) == 2  # an existing report is refused without --force, and left as it was
    assert (report / "anytime.json").read_bytes() == before
    assert "--force" in capsys.readouterr().err
    assert main(["evaluate", "--anytime", str(sessions)]) == 2
    assert "--model" in capsys.readouterr().err
