"""``vtac explore`` and ``vtac replay`` end to end on the simulated devices."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from recognition.clouds import load_points
from vtac.cli import main


def test_explore_then_replay_from_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "session"
    argv = ["explore", "--object", "hairpin", "--pose", "0.55", "0.0", "0.2", "--step", "0.03", "--seed", "2", "--json"]
    assert main([*argv, "-o", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert {"vertices", "points", "cloud", "session", "contacts", "aborts", "duration_s"} <= set(summary)
    assert summary["vertices"] == summary["completed"] > 0 and summary["aborts"] == 0
    assert Path(summary["session"]) == out / "session.mcap"
    cloud = load_points(summary["cloud"])
    assert len(cloud) == summary["points"] > 0
    contacts = np.load(out / "contacts.npz")
    assert len(contacts["points"]) == summary["contacts"]
    assert set(contacts.files) >= {"points", "forces", "modules", "vertices", "table", "cloud"}

    assert main(["replay", str(out), "-o", str(tmp_path / "again.pcd"), "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    assert replayed["identical"] is True and replayed["points"] == summary["points"]
    assert (tmp_path / "again.pcd").read_bytes() == Path(summary["cloud"]).read_bytes()

    # The same directory again is refused: sessions are never overwritten.
    assert main([*argv, "-o", str(out)]) == 2
    assert "holds a session" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["explore"], "-o DIR"),
        (["explore", "-o", "x", "--skin", "usb"], "expected sim, serial:URL"),
        (["explore", "-o", "x", "--arm", "fri:host"], "expected sim or fri:HOST:PORT"),
        (["explore", "-o", "x", "--skin", "serial:/dev/null"], "simulated skin needs the simulated arm"),
        (["replay", "/nonexistent/session"], "no session.mcap"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv: list[str], fragment: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert fragment in err and len(err.splitlines()) == 1


def test_explore_with_a_model_prints_the_recognised_object(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from recognition.model_io import save_model
    from recognition.pipeline import make_config, train

    argv = ["explore", "--object", "hairpin", "--pose", "0.55", "0.0", "0.2", "--step", "0.03", "--seed", "2", "--json"]
    assert main([*argv, "-o", str(tmp_path / "first")]) == 0
    first = json.loads(capsys.readouterr().out)
    # A 1-NN model that has seen this very tactile cloud as "hairpin" and two flat plates as "plate".
    rng = np.random.default_rng(0)
    plates = [np.column_stack([rng.uniform(0, 0.1, 300), rng.uniform(0, 0.1, 300), np.zeros(300)]) for _ in range(2)]
    clouds = [load_points(first["cloud"]), *plates]
    config = make_config("cmr", classifier="1nn", equalize=False)
    model = save_model(train(clouds, ["hairpin", "plate", "plate"], config=config), tmp_path / "model.npz")
    assert main([*argv, "--model", str(model), "-o", str(tmp_path / "second")]) == 0
    summary = json.loads(capsys.readouterr().out)
    recognition = summary["recognition"]
    assert set(recognition["scores"]) == {"hairpin", "plate"}
    # The nearest class is the one seen; the decision may still be "unknown": the second session runs on
    # an imperfect cell (latency, pose noise), its cloud is not the first one, and an unknown-object
    # threshold fitted on three clouds is tight.
    assert recognition["class"] == "hairpin" and recognition["score"] == max(recognition["scores"].values())
    assert recognition["label"] == ("unknown" if recognition["rejected"] else "hairpin")


def test_resume_from_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tests.exploration.conftest import run_simulated, session_config

    def interrupt(progress: object) -> None:
        if getattr(progress, "vertex", None) == 0:
            raise KeyboardInterrupt

    aborted = run_simulated(session_config("hairpin", grid__step=0.03), tmp_path, progress=interrupt)
    assert aborted.abort is not None and aborted.completed == 1
    assert main(["explore", "--resume", str(tmp_path), "--beta", "1.0"]) == 2
    assert "keeps its recorded settings" in capsys.readouterr().err
    assert main(["explore", "--resume", str(tmp_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["completed"] == summary["vertices"] > 1 and summary["aborts"] == 1
    assert len(summary["segments"]) == 2
    assert main(["explore", "--resume", str(tmp_path)]) == 2
    assert "nothing to resume" in capsys.readouterr().err


def test_explore_refuses_a_file_that_is_not_a_model_before_exploring(tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    model = tmp_path / "random.npz"
    np.savez(model, weights=np.random.default_rng(0).normal(size=10))
    out = tmp_path / "session"
    assert main(["explore", "--object", "hairpin", "--model", str(model), "-o", str(out), "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(model) in err[0] and "not a vtac model" in err[0]
    assert not out.exists()  # nothing explored, no session written
