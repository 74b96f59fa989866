"""``vtac evaluate`` end to end: table, JSON, report, cross-validation, label mismatch, cache."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from tests.recognition.test_pipeline import OBJECTS, write_dataset
from vtac.cli import main


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("data")
    return write_dataset(root / "visual", "visual", 6, seed=0), write_dataset(root / "tactile", "tactile", 5, seed=1)


@pytest.fixture(autouse=True)
def cache_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return tmp_path / "cache" / "vtac"


FAST = ["--descriptor", "esf", "--no-equalize", "--workers", "1", "--dimension", "5"]


def test_json_has_every_cell(datasets: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    visual, tactile = datasets
    assert main(["evaluate", "--source", str(visual), "--target", str(tactile), *FAST, "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["n_source"] == 24 and payload["n_target"] == 20
    cells = {(r["descriptor"], r["transfer"], r["classifier"]) for r in payload["results"]}
    classifiers = ("1nn", "3nn", "5nn", "svm-lin", "svm-rbf")
    assert cells == {("esf", t, c) for t in ("none", "pca", "tca", "sa", "gfk") for c in classifiers}
    assert all(0.0 <= r["accuracy"] <= 1.0 for r in payload["results"])


def test_table_and_report(tmp_path: Path, datasets: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    visual, tactile = datasets
    report = tmp_path / "report"
    assert main(["evaluate", "--source", str(visual), "--target", str(tactile), *FAST, "--transfer", "none,gfk",
                 "--classifier", "1nn,svm-rbf", "--report", str(report)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[1].split() == ["descriptor", "transfer", "1-NN", "SVM", "RBF"]
    assert [line.split()[:2] for line in out[3:5]] == [["esf", "none"], ["esf", "gfk"]]
    assert out[-1].startswith("best: esf + ")
    assert sorted(p.name for p in report.iterdir()) == ["confusion.json", "confusion.png", "results.csv"]
    confusion = json.loads((report / "confusion.json").read_text())
    assert confusion["labels"] == sorted(OBJECTS) and sum(map(sum, confusion["matrix"])) == 20


def test_cross_validation(datasets: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    visual, _ = datasets
    assert main(["evaluate", "--source", str(visual), "--cv", "3", *FAST, "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["mode"] == "cross-validation" and payload["folds"] == 3
    assert {r["transfer"] for r in payload["results"]} == {"none"}
    assert min(r["accuracy"] for r in payload["results"]) >= 0.75  # visual vs visual


def test_different_label_sets_are_scored_on_shared_labels(
    tmp_path: Path, datasets: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    visual, tactile = datasets
    partial = tmp_path / "partial"
    shutil.copytree(tactile, partial)
    shutil.rmtree(partial / "ell")
    shutil.copytree(tactile / "box", partial / "teapot")
    assert main(["evaluate", "--source", str(visual), "--target", str(partial), *FAST, "--transfer", "none",
                 "--classifier", "1nn", "--json"]) == 0
    captured = capsys.readouterr()
    payload = json.loads(captured.out)
    assert payload["results"][0]["n_scored"] == 15 and payload["target_only_labels"] == ["teapot"]
    assert "scoring only the 3 shared labels" in captured.err and "teapot" in captured.err


def test_cache_is_used_and_bypassed(cache_dir: Path, datasets: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    visual, tactile = datasets
    args = ["evaluate", "--source", str(visual), "--target", str(tactile), *FAST, "--transfer", "none", "--classifier", "1nn"]
    assert main([*args, "--no-cache"]) == 0
    assert not cache_dir.exists()
    assert main(args) == 0
    entries = sorted(cache_dir.rglob("*.npy"))
    assert len(entries) == 44
    stamps = [p.stat().st_mtime_ns for p in entries]
    assert main(args) == 0
    assert [p.stat().st_mtime_ns for p in sorted(cache_dir.rglob("*.npy"))] == stamps
    capsys.readouterr()


def test_bad_input(tmp_path: Path, datasets: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    visual, tactile = datasets
    assert main(["evaluate", "--source", str(visual), *FAST]) == 2
    assert "--target" in capsys.readouterr().err
    assert main(["evaluate", "--source", str(visual), "--target", str(tactile), "--cv", "5", *FAST]) == 2
    capsys.readouterr()
    assert main(["evaluate", "--source", str(visual), "--target", str(tactile), "--descriptor", "esf", "--no-equalize",
                 "--transfer", "gfk", "--workers", "1"]) == 2
    assert "d + 1 = 28 source samples, got 24" in capsys.readouterr().err
    assert main(["evaluate", "--source", str(visual), "--target", str(tactile), *FAST, "--transfer", "magic"]) == 2
    assert "unknown transfer method 'magic'" in capsys.readouterr().err
    empty = tmp_path / "empty-class"
    shutil.copytree(tactile, empty)
    (empty / "kettle").mkdir()
    assert main(["evaluate", "--source", str(visual), "--target", str(empty), *FAST]) == 2
    assert "kettle: empty class folder" in capsys.readouterr().err
