"""Outputs from the command line (docs/reliability.md, "Outputs"): never over a special file, an existing
one only with --force, checked before the work, a session's files never replaced by a replay."""

from __future__ import annotations

import itertools
import json
import os
import stat
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from calibration.model import SkinCalibration, nominal_calibration
from drivers.skin import SkinConfig, make_skin
from recognition.clouds import load_points, write_cloud
from recognition.model_io import load_model
from tests.recognition.test_pipeline import write_dataset
from vtac.cli import main

Capture = pytest.CaptureFixture[str]
FAST = ["--descriptor", "esf", "--no-equalize", "--workers", "1"]
EXPLORE = ["explore", "--object", "hairpin", "--pose", "0.55", "0.0", "0.2", "--step", "0.03", "--seed", "2", "--json"]
_channels = itertools.count()


def error_line(capsys: Capture) -> str:
    """The one line a refused command prints (no traceback)."""
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    return lines[0]


def snapshot(*paths: Path) -> dict[Path, bytes]:
    return {p: p.read_bytes() for p in paths}


@pytest.fixture(autouse=True)
def _cache_in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("data")
    labels = ("box", "cylinder")
    return (write_dataset(root / "visual", "visual", 5, seed=0, labels=labels),
            write_dataset(root / "tactile", "tactile", 5, seed=1, labels=labels))


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recorded session, explored with --force into a directory that held a stale cloud.pcd."""
    directory = tmp_path_factory.mktemp("session")
    stale = write_cloud(directory / "cloud.pcd", np.full((5, 3), 9.0))
    assert main([*EXPLORE, "-o", str(directory), "--force"]) == 0
    assert (directory / "session.mcap").is_file()
    assert not np.allclose(load_points(stale), 9.0)  # replaced by the session's own cloud
    return directory


# ---------------------------------------------------------------------------------------- special files


# Each command with its output at OUT; the inputs do not exist where they would be read only after the
# output check, so a refusal that names OUT shows the check came first.
COMMANDS: dict[str, Callable[[Path, str], list[str]]] = {
    "train": lambda tmp, out: ["train", "--source", str(tmp / "nosuch"), "-o", out],
    "equalize": lambda tmp, out: ["equalize", str(tmp / "nosuch.xyz"), out],
    "skin record": lambda tmp, out: ["skin", "record", "--serial", str(tmp / "no-tty"), "-o", out],
    "calibrate record-force": lambda tmp, out: ["calibrate", "record-force", "-o", out],
    "calibrate force": lambda tmp, out: ["calibrate", "force", "--recording", str(tmp / "nosuch.npz"), "-o", out],
    "calibrate show --png": lambda tmp, out: ["calibrate", "show", str(tmp / "nosuch.json"), "--png", out],
    "evaluate --report": lambda tmp, out: ["evaluate", "--source", str(tmp / "a"), "--target", str(tmp / "b"),
                                           "--report", out],
    "capture": lambda tmp, out: ["capture", "--object", "cup_mat", "-o", out],
    "explore": lambda tmp, out: [*EXPLORE, "-o", out],
    "demo": lambda tmp, out: ["demo", "--quick", "-o", out],
}
# the output's name where its suffix matters (the format or the transport is read from it)
NAMES = {"train": "out.npz", "equalize": "out.pcd", "skin record": "out.vtskin"}


@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_fifo_is_never_an_output(command: str, tmp_path: Path, capsys: Capture) -> None:
    fifo = tmp_path / NAMES.get(command, "out")
    os.mkfifo(fifo)
    for force in ([], ["--force"]):
        assert main([*COMMANDS[command](tmp_path, str(fifo)), *force]) == 2
        line = error_line(capsys)
        assert line.startswith(f"vtac {command.split()[0]}: error: {fifo}: a FIFO"), line
    assert stat.S_ISFIFO(fifo.lstat().st_mode)


@pytest.mark.parametrize("command", ["train", "equalize", "skin record", "calibrate force", "calibrate show --png"])
def test_a_symlink_to_a_device_is_never_written_through(command: str, tmp_path: Path, capsys: Capture) -> None:
    link = tmp_path / NAMES.get(command, "out")
    link.symlink_to("/dev/null")
    assert main([*COMMANDS[command](tmp_path, str(link)), "--force"]) == 2
    assert f"{link}: a symlink to /dev/null, a character device" in error_line(capsys)
    assert link.is_symlink() and os.readlink(link) == "/dev/null"


@pytest.mark.parametrize("command", ["evaluate --report", "capture", "explore", "demo"])
def test_a_symlink_to_a_device_is_no_output_directory(command: str, tmp_path: Path, capsys: Capture) -> None:
    link = tmp_path / "out"
    link.symlink_to("/dev/null")
    assert main([*COMMANDS[command](tmp_path, str(link)), "--force"]) == 2
    assert f"{link}: a character device, not a directory" in error_line(capsys)
    assert link.is_symlink() and os.readlink(link) == "/dev/null"


def test_a_device_node_is_refused(capsys: Capture) -> None:
    # the case of the issue (as root, train -o /dev/full turned the device into a regular file)
    assert main(["train", "--source", "nosuch", "-o", "/dev/full", "--force"]) == 2
    assert "/dev/full: a character device" in error_line(capsys)
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)


def test_an_empty_model_path_is_one_line(capsys: Capture) -> None:
    assert main(["train", "--source", "nosuch", "-o", ""]) == 2
    assert error_line(capsys) == "vtac train: error: '': an empty path is not a file name"


# ---------------------------------------------------------------------------------------- existing outputs


def test_train_refuses_an_existing_model_before_training_and_replaces_it_with_force(
    tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture
) -> None:
    visual, _ = datasets
    model = tmp_path / "models" / "m.npz"
    model.parent.mkdir()
    model.write_bytes(b"an older model")
    assert main(["train", "--source", str(tmp_path / "nosuch"), *FAST, "-o", str(model)]) == 2
    assert error_line(capsys) == f"vtac train: error: {model}: exists (give --force to replace it)"
    assert model.read_bytes() == b"an older model"
    assert main(["train", "--source", str(visual), *FAST, "-o", str(model), "--force"]) == 0
    assert list(load_model(model).classes) == ["box", "cylinder"]
    assert [p.name for p in model.parent.iterdir()] == ["m.npz"]  # no temporary file left


def test_equalize_refuses_an_existing_output(tmp_path: Path, capsys: Capture) -> None:
    source = str(write_cloud(tmp_path / "in.xyz", np.random.default_rng(0).normal(size=(50, 3)) * 0.02))
    out = write_cloud(tmp_path / "out.xyz", np.zeros((3, 3)))
    before = snapshot(out)
    assert main(["equalize", source, str(out), "--leaf", "0.01"]) == 2
    assert f"{out}: exists (give --force" in error_line(capsys)
    assert snapshot(out) == before
    assert main(["equalize", source, str(out), "--leaf", "0.01", "--force"]) == 0
    assert snapshot(out) != before and len(load_points(out)) > 3


def test_equalize_checks_the_output_format_before_the_work(tmp_path: Path, capsys: Capture) -> None:
    assert main(["equalize", str(tmp_path / "missing.pcd"), str(tmp_path / "out.las")]) == 2
    assert "out.las: unknown cloud format '.las'" in error_line(capsys)


def test_evaluate_report_is_checked_before_the_evaluation(
    tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture
) -> None:
    visual, tactile = datasets
    a_file = tmp_path / "report.txt"
    a_file.write_text("not a directory")
    # the datasets do not exist: the report is refused before anything is read or described
    assert main(["evaluate", "--source", str(tmp_path / "a"), "--target", str(tmp_path / "b"), "--report", str(a_file)]) == 2
    assert error_line(capsys) == f"vtac evaluate: error: {a_file}: a regular file, not a directory"

    report = tmp_path / "report"
    report.mkdir()
    (report / "results.csv").write_text("an earlier evaluation\n")
    (report / "notes.md").write_text("mine\n")
    argv = ["evaluate", "--source", str(visual), "--target", str(tactile), *FAST, "--transfer", "none", "--classifier", "1nn",
            "--resamples", "10", "--report", str(report)]
    assert main(argv) == 2
    assert error_line(capsys) == f"vtac evaluate: error: {report / 'results.csv'}: exists (give --force to replace it)"
    assert (report / "results.csv").read_text() == "an earlier evaluation\n"
    assert main([*argv, "--force"]) == 0
    capsys.readouterr()
    assert (report / "results.csv").read_text().startswith("descriptor,transfer,classifier")
    assert (report / "notes.md").read_text() == "mine\n"
    assert sorted(p.name for p in report.iterdir()) == ["confusion.json", "confusion.png", "notes.md", "results.csv"]


def test_capture_refuses_an_existing_dataset_unless_force(tmp_path: Path, capsys: Capture) -> None:
    dataset = tmp_path / "visual"
    argv = ["capture", "--object", "cup_mat", "--views", "2", "--poses", "1", "-o", str(dataset)]
    assert main([*argv, "--seed", "1"]) == 0
    capsys.readouterr()
    clouds = sorted((dataset / "cup_mat").glob("*.pcd"))
    before = snapshot(*(dataset / "cup_mat").iterdir())  # the clouds and their geometry sidecars
    assert main([*argv, "--seed", "2"]) == 2
    assert error_line(capsys) == (
        f"vtac capture: error: {dataset / 'cup_mat'}: holds 2 clouds already (give --force to replace them)"
    )
    assert snapshot(*(dataset / "cup_mat").iterdir()) == before
    # another object into the same dataset is no overwrite
    assert main(["capture", "--object", "mouse", "--views", "1", "--poses", "1", "-o", str(dataset)]) == 0
    capsys.readouterr()
    assert snapshot(*(dataset / "cup_mat").iterdir()) == before
    # --force with fewer views: the first is replaced, the older second one stays and is named
    assert main(["capture", "--object", "cup_mat", "--views", "1", "--poses", "1", "--seed", "2", "-o", str(dataset),
                 "--force"]) == 0
    err = capsys.readouterr().err
    assert f"note: {dataset / 'cup_mat'} keeps 1 clouds this capture does not replace (001.pcd)" in err
    assert clouds[0].read_bytes() != before[clouds[0]] and clouds[1].read_bytes() == before[clouds[1]]


def test_explore_refuses_a_directory_holding_only_a_cloud(tmp_path: Path, capsys: Capture) -> None:
    directory = tmp_path / "session"
    cloud = write_cloud(directory / "cloud.pcd", np.eye(3))
    before = snapshot(cloud)
    assert main([*EXPLORE, "-o", str(directory)]) == 2
    assert error_line(capsys) == f"vtac explore: error: {cloud}: exists (give --force to replace it)"
    assert snapshot(cloud) == before and sorted(p.name for p in directory.iterdir()) == ["cloud.pcd"]


def test_explore_never_replaces_a_session_even_with_force(session: Path, capsys: Capture) -> None:
    before = snapshot(*session.iterdir())
    assert main([*EXPLORE, "-o", str(session), "--force"]) == 2
    assert "holds a session already (resume it with --resume" in error_line(capsys)
    assert snapshot(*session.iterdir()) == before


def test_replay_never_writes_over_the_session_files(session: Path, tmp_path: Path, capsys: Capture) -> None:
    own = [session / n for n in ("cloud.pcd", "cloud.json", "contacts.npz", "session.mcap", "view.mcap")]
    before = snapshot(*own)
    # cloud.xyz: its contacts would be contacts.npz, its geometry sidecar cloud.json
    for output in ("cloud.pcd", "cloud.xyz", "session.mcap"):
        for force in ([], ["--force"]):
            assert main(["replay", str(session), "-o", str(session / output), "--beta", "3", *force]) == 2
            line = error_line(capsys)
            assert "a replay never replaces it" in line and "is the session's recorded" in line, line
    assert snapshot(*own) == before
    assert sorted(p.name for p in session.iterdir()) == ["cloud.json", "cloud.pcd", "contacts.npz", "session.mcap", "view.mcap"]


def test_replay_refuses_an_existing_cloud_or_contacts_file_unless_force(
    session: Path, tmp_path: Path, capsys: Capture
) -> None:
    out, contacts, sidecar = tmp_path / "again.pcd", tmp_path / "again.contacts.npz", tmp_path / "again.json"
    for earlier in (contacts, sidecar):
        earlier.write_bytes(b"of an earlier replay")
        assert main(["replay", str(session), "-o", str(out)]) == 2
        assert error_line(capsys) == f"vtac replay: error: {earlier}: exists (give --force to replace it)"
        assert earlier.read_bytes() == b"of an earlier replay" and not out.exists()
        earlier.unlink()
    contacts.write_bytes(b"of an earlier replay")
    sidecar.write_bytes(b"of an earlier replay")
    assert main(["replay", str(session), "-o", str(out), "--force", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["identical"] is True
    assert out.read_bytes() == (session / "cloud.pcd").read_bytes()
    assert set(np.load(contacts).files) >= {"points", "cloud"}
    assert json.loads(sidecar.read_text())["sensor"] == "skin"
    assert main(["replay", str(session), "-o", str(out), "--beta", "3"]) == 2
    assert error_line(capsys) == f"vtac replay: error: {out}: exists (give --force to replace it)"


def test_skin_record_refuses_an_existing_file_before_opening_the_skin(tmp_path: Path, capsys: Capture) -> None:
    out = tmp_path / "skin.log"
    out.write_text("an earlier recording\n")
    # no such serial port: the refusal names the recording, so it came before the skin was opened
    assert main(["skin", "record", "--serial", str(tmp_path / "no-tty"), "-o", str(tmp_path / "old.vtskin")]) == 2
    assert "no-tty" in error_line(capsys)  # (a new file: the port is what fails)
    (tmp_path / "old.vtskin").write_bytes(b"old")
    assert main(["skin", "record", "--serial", str(tmp_path / "no-tty"), "-o", str(tmp_path / "old.vtskin")]) == 2
    assert error_line(capsys) == f"vtac skin: error: {tmp_path / 'old.vtskin'}: exists (give --force to replace it)"
    channel = f"outputs-{os.getpid()}-{next(_channels)}"
    argv = ["skin", "record", "--can-channel", channel, "--sim", "--seconds", "0.3", "-o", str(out)]
    assert main(argv) == 2
    assert error_line(capsys) == f"vtac skin: error: {out}: exists (give --force to replace it)"
    assert out.read_text() == "an earlier recording\n"
    assert main([*argv, "--force"]) == 0
    capsys.readouterr()
    with make_skin(SkinConfig(type="replay", path=str(out))) as replay:
        assert len(list(replay.frames())) > 5
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # the temporary file was renamed


def test_calibrations_are_refused_unless_force_or_updated_in_place(tmp_path: Path, capsys: Capture) -> None:
    taken = nominal_calibration("SK-5C000002").save(tmp_path / "cal.json")
    other = tmp_path / "other.json"
    other.write_text("{}")
    before = snapshot(taken, other)
    for argv in (
        ["calibrate", "record-force", "-o", str(other)],
        ["calibrate", "force", "--recording", str(tmp_path / "nosuch.npz"), "-o", str(other)],
        ["calibrate", "geometry", "-o", str(other)],
        ["calibrate", "geometry", "-o", str(tmp_path / "new.json"), "--png", str(other)],
        ["calibrate", "tare", "--seed", "2", "--calibration", str(taken), "-o", str(other)],
        ["calibrate", "show", str(taken), "--png", str(other)],
    ):
        assert main(argv) == 2, argv
        assert error_line(capsys) == f"vtac calibrate: error: {other}: exists (give --force to replace it)", argv
    assert snapshot(taken, other) == before and not (tmp_path / "new.json").exists()
    # the calibration being updated is written back without --force (calibrate tare's documented default) ...
    assert main(["calibrate", "tare", "--seed", "2", "--calibration", str(taken), "-o", str(taken)]) == 0
    assert SkinCalibration.load(taken).records["tare"].procedure == "tare"
    # ... and another existing file with --force
    assert main(["calibrate", "tare", "--seed", "2", "--calibration", str(taken), "-o", str(other), "--force"]) == 0
    assert SkinCalibration.load(other).serial_number == "SK-5C000002"


def test_demo_force_allows_a_non_empty_directory_but_never_replaces_a_session(tmp_path: Path, capsys: Capture) -> None:
    directory = tmp_path / "demo"
    recorded = directory / "sessions" / "live" / "mouse" / "session.mcap"
    recorded.parent.mkdir(parents=True)
    recorded.write_bytes(b"a recorded session")
    assert main(["demo", "--quick", "-o", str(directory)]) == 2
    assert "directory is not empty" in error_line(capsys)
    assert main(["demo", "--quick", "-o", str(directory), "--force"]) == 2
    assert error_line(capsys) == (
        f"vtac demo: error: {directory}: holds the recorded session {recorded}, which is never replaced; choose another -o DIR"
    )
    assert recorded.read_bytes() == b"a recorded session"
