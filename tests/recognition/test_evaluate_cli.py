"""``vtac evaluate`` end to end: the default pipeline with its interval, per-class accuracy and confusion; the table,
JSON, report, cross-validation, label mismatch, cache."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from recognition.clouds import list_dataset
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
# no part flag: one pipeline, tl-cmr-plus (its d = 27 needs 28 clouds per domain; the fixture has 24 and 20)
DEFAULT = ["--pipeline", "tl-cmr-plus", "--no-equalize", "--workers", "1", "--dimension", "5"]


def _check_cell(cell: dict) -> None:
    """Interval around the accuracy, per-class accuracies read from the confusion matrix."""
    low, high = cell["ci95"]
    assert 0.0 <= low <= cell["accuracy"] <= high <= 1.0
    labels, matrix = cell["confusion"]["labels"], np.array(cell["confusion"]["matrix"])
    assert matrix.shape == (len(labels), len(labels)) and matrix.sum() == cell["n_scored"]
    assert np.trace(matrix) == round(cell["accuracy"] * cell["n_scored"])
    rows = matrix.sum(axis=1)
    assert cell["per_class"] == {label: matrix[i, i] / rows[i] for i, label in enumerate(labels) if rows[i]}


def test_one_pipeline_is_one_cell_as_vtac_train_builds_it(
    tmp_path: Path, datasets: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    visual, tactile = datasets
    assert main(["evaluate", "--source", str(visual), "--target", str(tactile), *DEFAULT, "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["mode"] == "cross-modal" and len(payload["results"]) == 1
    cell = payload["results"][0]
    assert (cell["pipeline"], cell["descriptor"], cell["transfer"], cell["classifier"]) == (
        "tl-cmr-plus", "modal-clue", "gfk", "svm-rbf")
    assert cell["n_scored"] == 20 and set(cell["per_class"]) == set(OBJECTS)
    assert cell["confusion"]["labels"] == sorted(OBJECTS)
    _check_cell(cell)
    assert payload["bootstrap"] == {"resamples": 2000, "level": 0.95, "seed": 0}
    # the same model as the default of vtac train, recognising the target clouds with vtac recognize
    model = tmp_path / "plus.npz"
    assert main(["train", "--source", str(visual), "--target", str(tactile), *DEFAULT, "-o", str(model)]) == 0
    assert "tl-cmr-plus modal-clue + gfk + svm-rbf" in capsys.readouterr().out
    pairs = list_dataset(tactile)
    assert main(["recognize", "--model", str(model), *(str(path) for _, path in pairs), "--json", "--workers", "1"]) == 0
    predicted = [json.loads(line)["label"] for line in capsys.readouterr().out.splitlines()]
    labels = cell["confusion"]["labels"]
    matrix = np.zeros((len(labels), len(labels)), dtype=int)
    for (truth, _), label in zip(pairs, predicted, strict=True):
        matrix[labels.index(truth), labels.index(label)] += 1
    assert matrix.tolist() == cell["confusion"]["matrix"]


def test_default_text_and_report(tmp_path: Path, datasets: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    visual, tactile = datasets
    report = tmp_path / "report"
    args = ["evaluate", "--source", str(visual), "--target", str(tactile), *DEFAULT, "--seed", "7"]
    assert main([*args, "--report", str(report)]) == 0
    text = capsys.readouterr().out
    assert main([*args, "--json"]) == 0
    cell = json.loads(capsys.readouterr().out)["results"][0]
    lines = text.splitlines()
    assert lines[1] == "tl-cmr-plus: modal-clue + gfk + svm-rbf"
    low, high = cell["ci95"]
    assert lines[2].startswith(f"accuracy {100 * cell['accuracy']:.1f} % (95 % CI {100 * low:.1f}-{100 * high:.1f} %)")
    for label, accuracy in cell["per_class"].items():  # one line per class: clouds, right, accuracy
        row = next(line.split() for line in lines if line.split()[:1] == [label])
        assert row[1:] == ["5", str(round(5 * accuracy)), f"{100 * accuracy:.1f}%"]
    matrix = cell["confusion"]["matrix"]
    for i, label in enumerate(cell["confusion"]["labels"]):  # the confusion matrix, '.' for zero
        row = next(line.split() for line in lines if line.split()[:2] == [str(i + 1), label])
        assert row[2:] == [str(v) if v else "." for v in matrix[i]]
    assert "seed 7" in lines[-1]
    assert sorted(p.name for p in report.iterdir()) == ["confusion.json", "confusion.png", "results.csv"]
    written = json.loads((report / "confusion.json").read_text())
    assert written["ci95"] == cell["ci95"] and written["per_class"] == cell["per_class"] and written["matrix"] == matrix
    assert written["pipeline"] == "tl-cmr-plus" and written["bootstrap"]["seed"] == 7
    rows = (report / "results.csv").read_text().splitlines()
    assert rows[0].split(",")[-2:] == ["ci95_low", "ci95_high"] and len(rows) == 2


def test_pipeline_alone_is_that_pipeline_and_the_table_describes_each_role(
    datasets: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    visual, tactile = datasets
    args = ["evaluate", "--source", str(visual), "--target", str(tactile), *DEFAULT, "--json"]
    assert main([*args, "--pipeline", "cmr"]) == 0
    cells = json.loads(capsys.readouterr().out)["results"]
    assert [(c["pipeline"], c["descriptor"], c["transfer"], c["classifier"]) for c in cells] == [("cmr", "clue", "none", "5nn")]
    assert main(args) == 0
    default = json.loads(capsys.readouterr().out)["results"][0]
    # the same pipeline as a table cell: source described as camera clouds, target as skin clouds, as by default
    assert main([*args, "--pipeline", "tl-cmr-plus", "--descriptor", "modal-clue", "--transfer", "gfk",
                 "--classifier", "svm-rbf,1nn"]) == 0
    table = json.loads(capsys.readouterr().out)["results"]
    assert [c["classifier"] for c in table] == ["svm-rbf", "1nn"]
    assert table[0] == default
    assert main([*args, "--seed", "-1"]) == 2
    assert "--seed" in capsys.readouterr().err


def test_explicit_part_flags_keep_the_full_table(datasets: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    visual, tactile = datasets
    assert main(["evaluate", "--source", str(visual), "--target", str(tactile), "--descriptor", "all", "--no-equalize",
                 "--workers", "1", "--dimension", "5", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    classifiers = ("1nn", "3nn", "5nn", "svm-lin", "svm-rbf")
    transfers = ("none", "pca", "tca", "sa", "gfk")
    cells = {(r["descriptor"], r["transfer"], r["classifier"]) for r in payload["results"]}
    assert cells == {(d, t, c) for d in ("esf", "shot", "clue") for t in transfers for c in classifiers}
    assert {r["pipeline"] for r in payload["results"] if r["transfer"] == "none"} == {"cmr"}
    assert {r["pipeline"] for r in payload["results"] if r["transfer"] != "none"} == {"tl-cmr"}
    for cell in payload["results"]:
        _check_cell(cell)


def test_cross_validation_without_part_flags_is_the_monomodal_seed_table(
    datasets: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    visual, _ = datasets
    assert main(["evaluate", "--source", str(visual), "--cv", "3", "--no-equalize", "--workers", "1", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["mode"] == "cross-validation" and len(payload["results"]) == 15
    assert {(r["descriptor"], r["transfer"], r["pipeline"]) for r in payload["results"]} == {
        (d, "none", "cmr") for d in ("esf", "shot", "clue")}


def test_command_defaults_equal_the_library_constants() -> None:
    from recognition import evaluate, metrics
    from vtac.commands import evaluate as command
    from vtac.commands import train

    assert command.DEFAULT_PIPELINE == train.DEFAULT_PIPELINE == evaluate.DEFAULT_PIPELINE
    assert command.BOOTSTRAP_RESAMPLES == metrics.BOOTSTRAP_RESAMPLES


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
    assert out[-1].startswith("best: esf + ") and "95 % CI" in out[-1]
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
