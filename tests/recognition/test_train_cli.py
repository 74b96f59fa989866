"""``vtac train`` / ``vtac recognize`` end to end on synthetic visual and tactile datasets."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from recognition.clouds import list_dataset
from recognition.model_io import load_model
from tests.recognition.test_pipeline import OBJECTS, write_dataset
from vtac.cli import main

Capture = pytest.CaptureFixture[str]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("data")
    return write_dataset(root / "visual", "visual", 6, seed=0), write_dataset(root / "tactile", "tactile", 5, seed=1)


@pytest.fixture(autouse=True)
def _cache_in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return tmp_path / "cache"


FAST = ["--descriptor", "esf", "--no-equalize", "--workers", "1"]


def test_train_tl_cmr_then_recognize_json(tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture) -> None:
    visual, tactile = datasets
    model = tmp_path / "model.npz"
    assert main(["train", "--source", str(visual), "--target", str(tactile), "--pipeline", "tl-cmr", "--transfer", "gfk",
                 "--dimension", "5", "--classifier", "1nn", *FAST, "-o", str(model)]) == 0
    out = capsys.readouterr().out
    assert "tl-cmr esf + gfk + 1nn" in out and "4 classes, 24 source / 20 target clouds" in out
    clouds = [str(path) for _, path in list_dataset(tactile)][:6]
    assert main(["recognize", "--model", str(model), *clouds, "--json", "--workers", "1"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [row["path"] for row in rows] == clouds
    for row in rows:
        assert row["label"] in OBJECTS
        assert set(row["scores"]) == set(OBJECTS)
        assert row["scores"][row["label"]] == max(row["scores"].values())
    header = json.loads(np.load(model, allow_pickle=False)["meta"].tobytes())
    assert header["config"]["transfer_params"] == {"n_components": 5}
    assert header["unknown_space"] == "mapped"


def test_train_with_the_truncated_unknown_score(tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture) -> None:
    visual, tactile = datasets
    model = tmp_path / "model.npz"
    assert main(["train", "--source", str(visual), "--target", str(tactile), "--pipeline", "tl-cmr", "--transfer", "gfk",
                 "--dimension", "5", "--classifier", "1nn", "--unknown-score", "truncated", *FAST, "-o", str(model)]) == 0
    header = json.loads(np.load(model, allow_pickle=False)["meta"].tobytes())
    assert header["unknown_space"] == "truncated"
    clouds = [str(path) for _, path in list_dataset(tactile)][:2]
    capsys.readouterr()
    assert main(["recognize", "--model", str(model), *clouds, "--json", "--workers", "1"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(rows) == 2 and all(0.0 <= row["unknown"] <= 1.0 for row in rows)
    assert main(["train", "--source", str(visual), "--unknown-score", "cosine", *FAST, "-o", str(tmp_path / "m.npz")]) == 2


def test_train_tl_cmr_plus_with_target(tmp_path: Path, capsys: Capture) -> None:
    # d = 27 (the pipeline's documented subspace dimension) needs 28 clouds per domain
    visual = write_dataset(tmp_path / "visual", "visual", 8, seed=0)
    tactile = write_dataset(tmp_path / "tactile", "tactile", 7, seed=1)
    model = tmp_path / "plus.npz"
    assert main(["train", "--pipeline", "tl-cmr-plus", "--source", str(visual), "--target", str(tactile), "--no-equalize",
                 "--workers", "1", "-o", str(model)]) == 0
    assert "tl-cmr-plus modal-clue + gfk + svm-rbf, 4 classes, 32 source / 28 target clouds" in capsys.readouterr().out
    loaded = load_model(model)
    assert loaded.config.type == "tl-cmr-plus" and loaded.feature_model.n_components_ == 27
    # the recognised clouds are described as skin (target) clouds
    cloud = next(iter(list_dataset(tactile)))[1]
    assert main(["recognize", "--model", str(model), str(cloud), "--json", "--workers", "1"]) == 0
    row = json.loads(capsys.readouterr().out)
    np.testing.assert_array_equal(
        [row["scores"][c] for c in loaded.classes], loaded.predict_features(loaded.X_target[:1]).scores[0]
    )


def test_part_flags_replace_the_default_pipelines_parts(tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture) -> None:
    visual, tactile = datasets
    model = tmp_path / "m.npz"
    assert main(["train", "--source", str(visual), "--target", str(tactile), "--classifier", "1nn", "--dimension", "5",
                 *FAST, "-o", str(model)]) == 0
    assert "tl-cmr-plus esf + gfk + 1nn" in capsys.readouterr().out
    # no transfer: the source-only CMR, which does not use the target
    assert main(["train", "--source", str(visual), "--target", str(tactile), "--transfer", "none", *FAST,
                 "-o", str(model), "--force"]) == 0
    captured = capsys.readouterr()
    assert "cmr esf + none + 5nn" in captured.out and "--target is not used" in captured.err


def test_train_defaults_to_cmr_without_target(tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture) -> None:
    visual, _ = datasets
    model = tmp_path / "cmr.npz"
    assert main(["train", "--source", str(visual), *FAST, "-o", str(model)]) == 0
    assert "cmr esf + none + 5nn" in capsys.readouterr().out
    views = [str(path) for label, path in list_dataset(visual) if path.name == "000.pcd"]
    assert main(["recognize", "--model", str(model), *views]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(OBJECTS)
    # a source-only model recognises the very views it was trained on
    assert [line.split("\t")[1] for line in lines] == [Path(v).parent.name for v in views]


def test_train_with_equalization(tmp_path: Path) -> None:
    pytest.importorskip("recognition.equalize")
    labels = ("box", "cylinder")
    visual = write_dataset(tmp_path / "visual", "visual", 5, seed=5, labels=labels)
    tactile = write_dataset(tmp_path / "tactile", "tactile", 5, seed=6, labels=labels)
    model = tmp_path / "eq.npz"
    assert main(["train", "--source", str(visual), "--target", str(tactile), "--descriptor", "esf", "--transfer", "sa",
                 "--dimension", "4", "-o", str(model), "--workers", "2"]) == 0
    assert json.loads(np.load(model, allow_pickle=False)["meta"].tobytes())["config"]["equalize"] is True


def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture) -> None:
    visual, tactile = datasets
    assert main(["train", "--source", str(visual), "--pipeline", "tl-cmr", *FAST, "-o", str(tmp_path / "m.npz")]) == 2
    assert "needs --target" in capsys.readouterr().err
    assert main(["train", "--source", str(visual), "--target", str(tactile), "--pipeline", "cmr", "--transfer", "gfk", *FAST,
                 "-o", str(tmp_path / "m.npz")]) == 2
    assert "does not take transfer 'gfk'" in capsys.readouterr().err
    # d = 27 needs 28 target clouds; there are 20
    assert main(["train", "--source", str(visual), "--target", str(tactile), *FAST, "-o", str(tmp_path / "m.npz")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "d + 1 = 28" in err
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"PK\x03\x04 not really a zip")
    cloud = str(next(iter(list_dataset(tactile)))[1])
    assert main(["recognize", "--model", str(corrupt), cloud]) == 2
    assert "vtac recognize: error:" in capsys.readouterr().err
    empty = tmp_path / "with-empty"
    write_dataset(empty, "visual", 2, seed=3, labels=("box", "plate"))
    (empty / "mug").mkdir()
    assert main(["train", "--source", str(empty), *FAST, "-o", str(tmp_path / "m.npz")]) == 2
    assert "mug: empty class folder" in capsys.readouterr().err


def test_recognize_reports_every_cloud_of_a_batch(tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture) -> None:
    visual, tactile = datasets
    model = tmp_path / "cmr.npz"  # with equalization, which a scattered cloud fails
    assert main(["train", "--source", str(visual), "--classifier", "1nn", "--descriptor", "esf", "--workers", "1",
                 "-o", str(model)]) == 0
    capsys.readouterr()
    good = [str(path) for _, path in list_dataset(tactile)][:2]
    identical = tmp_path / "identical.npy"
    np.save(identical, np.full((200, 3), 0.01))
    short = tmp_path / "short.xyz"
    short.write_text("0 0 0\n1 1 1\n")
    scattered = tmp_path / "scattered.npy"  # passes the checks, fails inside the descriptor step (no 3 neighbours)
    np.save(scattered, np.eye(4, 3) * 0.9)
    argv = ["recognize", "--model", str(model), good[0], str(identical), str(short), str(tmp_path / "missing.pcd"),
            str(scattered), good[1], "--workers", "1", "--no-cache"]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert [line.split("\t")[0] for line in captured.out.splitlines()] == good
    errors = captured.err.strip().splitlines()
    assert len(errors) == 4 and all(line.startswith("vtac recognize: error: ") for line in errors)
    for path, line in zip([identical, short, tmp_path / "missing.pcd", scattered], errors, strict=True):
        assert str(path) in line
    assert main(["recognize", "--model", str(model), *good, "--workers", "1"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 2


def test_train_with_fewer_clouds_than_the_classifier_needs(tmp_path: Path, capsys: Capture) -> None:
    rng = np.random.default_rng(3)
    for label, count in (("a", 2), ("b", 1)):
        for i in range(count):
            (tmp_path / "few" / label).mkdir(parents=True, exist_ok=True)
            np.save(tmp_path / "few" / label / f"{i}.npy", rng.uniform(0, 0.05, (200, 3)))
    argv = ["train", "--source", str(tmp_path / "few"), "-o", str(tmp_path / "m.npz"), *FAST]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs at least 5 source clouds, got 3" in err[0]
    assert not (tmp_path / "m.npz").exists()
    assert main([*argv, "--classifier", "3nn"]) == 0
