"""Evaluation harness: the accuracy table, target labels only for scoring, label-set mismatch, CV, reports."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from recognition.classifiers import CLASSIFIERS
from recognition.errors import DatasetError, PipelineConfigError
from recognition.evaluate import cross_validate_features, evaluate_features, parse_names, write_report
from recognition.pipeline import fit_recognizer, make_config
from recognition.transfer import TRANSFERS, canonical_transfer_name
from tests.recognition.test_transfer import shifted_domains

PARAMS = {name: {"n_components": 8} for name in ("pca", "tca", "sa", "gfk")}


@pytest.fixture(scope="module")
def domains() -> tuple[dict[str, np.ndarray], np.ndarray, dict[str, np.ndarray], np.ndarray]:
    Xs, ys, Xt, yt = shifted_domains(0)
    Xs2, _, Xt2, _ = shifted_domains(0, tilt=1.0)
    ls, lt = np.array([f"o{v:02d}" for v in ys]), np.array([f"o{v:02d}" for v in yt])
    return {"esf": Xs, "clue": Xs2}, ls, {"esf": Xt, "clue": Xt2}, lt


def test_table_has_every_combination(domains) -> None:  # type: ignore[no-untyped-def]
    source, ys, target, yt = domains
    evaluation = evaluate_features(source, ys, target, yt, transfer_params=PARAMS)
    combos = {(r.descriptor, r.transfer, r.classifier) for r in evaluation.results}
    assert combos == {(d, t, c) for d in ("esf", "clue") for t in TRANSFERS for c in CLASSIFIERS}
    assert all(0.0 <= r.accuracy <= 1.0 and r.n_scored == 75 for r in evaluation.results)
    assert {r.pipeline for r in evaluation.results if r.transfer == "none"} == {"cmr"}
    assert {r.pipeline for r in evaluation.results if r.transfer != "none"} == {"tl-cmr"}
    accuracy = {(r.descriptor, r.transfer, r.classifier): r.accuracy for r in evaluation.results}
    assert accuracy[("esf", "gfk", "1nn")] > accuracy[("esf", "none", "1nn")] + 0.4
    for r in evaluation.results:
        assert r.confusion.sum() == 75 and np.trace(r.confusion) == round(r.accuracy * 75)
    table = evaluation.table()
    lines = table.splitlines()
    assert lines[0].split()[:2] == ["descriptor", "transfer"] and "SVM RBF" in lines[0]
    assert len(lines) == 2 + 2 * len(TRANSFERS)
    gfk_row = next(line for line in lines if line.split()[:2] == ["esf", "gfk"])
    assert gfk_row.split()[2] == f"{100 * accuracy[('esf', 'gfk', '1nn')]:.1f}"
    payload = json.loads(json.dumps(evaluation.to_json()))
    assert payload["n_source"] == 600 and payload["n_target"] == 75
    assert {"descriptor", "transfer", "classifier", "accuracy"} <= set(payload["results"][0])


def test_cells_equal_the_accuracy_of_a_trained_model(domains) -> None:  # type: ignore[no-untyped-def]
    source, ys, target, yt = domains
    evaluation = evaluate_features(source, ys, target, yt, transfers=["tca", "gfk"], classifiers=["3nn", "svm-rbf"],
                                   transfer_params=PARAMS)
    for r in evaluation.results:
        config = make_config("tl-cmr", descriptor=r.descriptor, transfer=r.transfer, classifier=r.classifier,
                             transfer_params=PARAMS[r.transfer], check_descriptor=False)
        model = fit_recognizer(config, source[r.descriptor], ys, target[r.descriptor])
        assert np.mean(np.array(model.predict_features(target[r.descriptor]).labels) == yt) == pytest.approx(r.accuracy)


def test_target_labels_are_used_only_to_score(domains) -> None:  # type: ignore[no-untyped-def]
    source, ys, target, yt = domains
    shuffled = np.random.default_rng(0).permutation(yt)
    kwargs = {"transfers": ["gfk", "tca"], "classifiers": ["1nn", "svm-rbf"], "transfer_params": PARAMS}
    first = evaluate_features({"esf": source["esf"]}, ys, {"esf": target["esf"]}, yt, **kwargs)  # type: ignore[arg-type]
    second = evaluate_features({"esf": source["esf"]}, ys, {"esf": target["esf"]}, shuffled, **kwargs)  # type: ignore[arg-type]
    for a, b in zip(first.results, second.results, strict=True):
        # the same predictions: the column sums (how often each label was predicted) cannot change
        np.testing.assert_array_equal(a.confusion.sum(axis=0), b.confusion.sum(axis=0))


def test_only_shared_labels_are_scored_and_it_is_said(domains) -> None:  # type: ignore[no-untyped-def]
    source, ys, target, yt = domains
    yt = yt.astype(object)
    yt[yt == "o00"] = "unknown-object"  # a touched object never seen
    keep = ys != "o01"  # an object seen but never touched... and one more source-only class
    source = {k: v[keep] for k, v in source.items()}
    evaluation = evaluate_features(source, ys[keep], target, yt, transfers=["none"], classifiers=["1nn"])
    result = evaluation.results[0]
    assert result.n_scored == 65  # 75 minus 5 "unknown-object" minus 5 "o01" not in source
    assert evaluation.target_only_labels == ("o01", "unknown-object")
    assert evaluation.source_only_labels == ("o00",)
    assert any("shared labels" in note and "unknown-object" in note for note in evaluation.notes)
    with pytest.raises(DatasetError, match="share no label"):
        evaluate_features(source, ys[keep], target, np.full(75, "zzz"))


def test_cross_validation_is_monomodal_and_pools_every_fold() -> None:
    Xs, ys, _, _ = shifted_domains(3)
    labels = np.array([f"o{v}" for v in ys])
    evaluation = cross_validate_features({"esf": Xs}, labels, classifiers=["1nn", "svm-lin"], folds=10)
    assert evaluation.mode == "cross-validation" and evaluation.folds == 10
    assert all(r.n_scored == 600 and r.confusion.sum() == 600 for r in evaluation.results)
    assert min(r.accuracy for r in evaluation.results) > 0.9  # visual to visual: no domain shift
    assert not evaluation.notes
    few = cross_validate_features({"esf": Xs[::8]}, labels[::8], classifiers=["1nn"], folds=10)
    assert any("unstratified" in note for note in few.notes)
    with pytest.raises(PipelineConfigError, match="folds"):
        cross_validate_features({"esf": Xs[:5]}, labels[:5], folds=10)


def test_report_files(tmp_path: Path, domains) -> None:  # type: ignore[no-untyped-def]
    source, ys, target, yt = domains
    evaluation = evaluate_features(source, ys, target, yt, transfers=["none", "gfk"], classifiers=["1nn", "5nn"],
                                   transfer_params=PARAMS)
    paths = write_report(evaluation, tmp_path / "report")
    assert sorted(p.name for p in paths) == ["confusion.json", "confusion.png", "results.csv"]
    assert (tmp_path / "report" / "confusion.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with open(tmp_path / "report" / "results.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 2 * 2 * 2
    best = evaluation.best()
    confusion = json.loads((tmp_path / "report" / "confusion.json").read_text())
    assert (confusion["descriptor"], confusion["transfer"], confusion["classifier"]) == (best.descriptor, best.transfer,
                                                                                         best.classifier)
    assert np.trace(confusion["matrix"]) == round(best.accuracy * 75)
    assert best.accuracy == pytest.approx(max(float(r["accuracy"]) for r in rows), abs=1e-6)


def test_name_lists() -> None:
    assert parse_names("all", list(TRANSFERS), canonical_transfer_name) == list(TRANSFERS)
    assert parse_names("gfk, SA,gfk", list(TRANSFERS), canonical_transfer_name) == ["gfk", "sa"]
    assert parse_names(None, ["none"], canonical_transfer_name) == ["none"]
