"""``vtac featurize`` and ``vtac train`` / ``vtac evaluate --features``: stores on the command line, and their refusals."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from recognition.evaluate import describe_config_dataset
from recognition.model_io import load_model
from recognition.pipeline import make_config
from recognition.store import FeatureStore, read_features
from tests.recognition.test_pipeline import write_dataset
from vtac.cli import main

Capture = pytest.CaptureFixture[str]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("featurize-cli")
    return write_dataset(root / "visual", "visual", 6, seed=0), write_dataset(root / "tactile", "tactile", 4, seed=1)


@pytest.fixture(autouse=True)
def _cache_in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


def _stores(tmp_path: Path, datasets: tuple[Path, Path]) -> tuple[Path, Path]:
    visual, tactile = datasets
    source, target = tmp_path / "visual.store", tmp_path / "tactile.store"
    assert main(["featurize", str(visual), "-o", str(source), "--cell", str(tactile), "--workers", "1", "--quiet"]) == 0
    assert main(["featurize", str(tactile), "-o", str(target), "--role", "target", "--workers", "1", "--quiet"]) == 0
    return source, target


def test_constants_written_out_in_the_command_match_the_library() -> None:
    from recognition.evaluate import DEFAULT_PIPELINE
    from recognition.featurize import DEFAULT_BATCH
    from vtac.commands import featurize

    assert (featurize.DEFAULT_PIPELINE, featurize.DEFAULT_BATCH) == (DEFAULT_PIPELINE, DEFAULT_BATCH)


def test_featurize_then_resume(tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture) -> None:
    visual, _ = datasets
    store = tmp_path / "s"
    assert main(["featurize", str(visual), "-o", str(store), "--workers", "1", "--batch-size", "10", "--quiet"]) == 0
    assert "24 of 24 clouds (24 added now, 0 already there)" in capsys.readouterr().out
    assert len(FeatureStore(store).parts()) == 3
    assert main(["featurize", str(visual), "-o", str(store), "--workers", "1", "--quiet"]) == 0
    assert "(0 added now, 24 already there)" in capsys.readouterr().out


def test_train_and_evaluate_on_stores_equal_training_on_the_clouds(
    tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture
) -> None:
    visual, tactile = datasets
    source, target = _stores(tmp_path, datasets)
    assert main(["train", "--features", str(source), "--target-features", str(target), "-o", str(tmp_path / "m.npz")]) == 0
    assert "touch-bridge-gfk touch-shape + gfk + svm-rbf, 4 classes, 24 source / 16 target rows" in capsys.readouterr().out
    from_store = load_model(tmp_path / "m.npz")
    clouds = ["--source", str(visual), "--target", str(tactile), "--workers", "1"]
    assert main(["train", *clouds, "-o", str(tmp_path / "c.npz")]) == 0
    from_clouds = load_model(tmp_path / "c.npz")
    assert from_store.config == from_clouds.config
    np.testing.assert_array_equal(from_store.X_source, from_clouds.X_source)
    np.testing.assert_array_equal(from_store.X_target, from_clouds.X_target)
    capsys.readouterr()
    assert main(["evaluate", "--features", str(source), "--target-features", str(target), "--json", "--resamples", "50"]) == 0
    on_store = json.loads(capsys.readouterr().out)
    assert main(["evaluate", *clouds, "--json", "--resamples", "50"]) == 0
    on_clouds = json.loads(capsys.readouterr().out)
    assert on_store["results"][0]["accuracy"] == on_clouds["results"][0]["accuracy"]


def test_a_source_store_alone_trains_the_source_only_pipeline_and_cross_validates(
    tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture
) -> None:
    source, _ = _stores(tmp_path, datasets)
    capsys.readouterr()
    assert main(["train", "--features", str(source), "--classifier", "nystroem", "-o", str(tmp_path / "m.npz")]) == 0
    assert "touch-bridge touch-shape + none + nystroem" in capsys.readouterr().out
    assert load_model(tmp_path / "m.npz").config.classifier == "nystroem"  # refitted and checked on load
    assert main(["evaluate", "--features", str(source), "--cv", "3", "--classifier", "ann-1nn", "--json", "--resamples", "20"]) \
        == 0
    result = json.loads(capsys.readouterr().out)["results"][0]
    assert result["classifier"] == "ann-1nn" and 0.0 <= result["accuracy"] <= 1.0


def test_stores_of_another_descriptor_or_role_are_refused(tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture) -> None:
    visual, tactile = datasets
    source, target = _stores(tmp_path, datasets)
    other = tmp_path / "clue.store"
    cmr = ["--pipeline", "cmr", "--no-equalize", "--workers", "1", "--quiet"]
    assert main(["featurize", str(visual), "-o", str(other), *cmr]) == 0
    capsys.readouterr()
    assert main(["train", "--features", str(other), "--target-features", str(target), "--pipeline", "touch-bridge-gfk",
                 "-o", str(tmp_path / "m.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the source store holds clue {}, the target store touch-shape" in err[0]
    assert main(["train", "--features", str(other), "--pipeline", "touch-bridge", "-o", str(tmp_path / "m.npz")]) == 2
    assert "is not what pipeline 'touch-bridge' computes for source clouds" in capsys.readouterr().err
    assert main(["train", "--features", str(target), "-o", str(tmp_path / "m.npz")]) == 2
    assert "holds target descriptors" in capsys.readouterr().err
    assert main(["train", "--features", str(source), "--source", str(visual), "-o", str(tmp_path / "m.npz")]) == 2
    assert "not both" in capsys.readouterr().err
    assert not (tmp_path / "m.npz").exists()


def test_a_store_of_another_descriptor_version_is_refused_in_one_line(
    tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture
) -> None:
    visual, _ = datasets
    store = tmp_path / "s"
    assert main(["featurize", str(visual), "-o", str(store), "--workers", "1", "--quiet"]) == 0
    manifest = json.loads((store / "manifest.json").read_text())
    manifest["descriptor_version"] = "0.0.9"
    (store / "manifest.json").write_text(json.dumps(manifest))
    before = sorted((p.name, p.stat().st_mtime_ns) for p in store.iterdir())
    capsys.readouterr()
    assert main(["featurize", str(visual), "-o", str(store), "--workers", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "descriptor version 0.0.9, this is descriptor version" in err[0]
    assert main(["train", "--features", str(store), "-o", str(tmp_path / "m.npz")]) == 2
    assert "0.0.9" in capsys.readouterr().err
    assert sorted((p.name, p.stat().st_mtime_ns) for p in store.iterdir()) == before  # nothing rewritten
    assert main(["featurize", str(visual), "-o", str(store), "--workers", "1", "--quiet", "--force"]) == 0
    assert len(read_features(store).paths) == 24


def test_a_store_of_another_role_is_refused_unless_forced(tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture) -> None:
    visual, _ = datasets
    store = tmp_path / "s"
    assert main(["featurize", str(visual), "-o", str(store), "--workers", "1", "--quiet"]) == 0
    parts = FeatureStore(store).parts()
    assert main(["featurize", str(visual), "-o", str(store), "--role", "target", "--workers", "1", "--quiet"]) == 2
    assert "holds 'source' as role" in capsys.readouterr().err
    assert FeatureStore(store).parts() == parts
    (tmp_path / "file").write_text("x")
    assert main(["featurize", str(visual), "-o", str(tmp_path / "file"), "--quiet"]) == 2
    assert "not a store directory" in capsys.readouterr().err


def test_an_unreachable_scheduler_is_one_line_within_ten_seconds(
    tmp_path: Path, datasets: tuple[Path, Path], capsys: Capture
) -> None:
    visual, _ = datasets
    with socket.socket() as probe:  # a port nothing listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    start = time.monotonic()
    assert main(["featurize", str(visual), "-o", str(tmp_path / "s"), "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    assert time.monotonic() - start < 10.0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"vtac featurize: error: cannot reach the Dask scheduler at tcp://127.0.0.1:{port}")
    assert not (tmp_path / "s").exists()


def test_store_rows_match_the_clouds_as_the_pipeline_describes_them(tmp_path: Path, datasets: tuple[Path, Path]) -> None:
    visual, tactile = datasets
    _, target = _stores(tmp_path, datasets)
    X, labels = describe_config_dataset(make_config("touch-bridge-gfk"), tactile, "target", workers=1)
    stored = read_features(target)
    assert stored.labels == labels
    np.testing.assert_array_equal(stored.X, X)
