"""Evaluation harness: the accuracy table, target labels only for scoring, label-set mismatch, CV, reports,
bootstrap intervals, per-class accuracy, one-pipeline evaluations."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from recognition.classifiers import CLASSIFIERS
from recognition.errors import DatasetError, PipelineConfigError
from recognition.evaluate import cross_validate_features, evaluate_config, evaluate_features, parse_names
from recognition.metrics import bootstrap_ci
from recognition.pipeline import fit_recognizer, make_config
from recognition.reporting import write_report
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
        predicted = np.array(model.predict_features(target[r.descriptor]).labels)
        assert np.mean(predicted == yt) == pytest.approx(r.accuracy)
        # per-class accuracy and confusion agree with the trained model's own predictions
        for label, accuracy in r.per_class.items():
            assert accuracy == pytest.approx(np.mean(predicted[yt == label] == label))
        i, j = r.labels.index(yt[0]), r.labels.index(predicted[0])
        assert r.confusion[i, j] == np.sum((yt == yt[0]) & (predicted == predicted[0]))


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
    assert {"ci95_low", "ci95_high"} <= set(rows[0])
    assert all(float(r["ci95_low"]) <= float(r["accuracy"]) <= float(r["ci95_high"]) for r in rows)
    best = evaluation.best()
    confusion = json.loads((tmp_path / "report" / "confusion.json").read_text())
    assert confusion["ci95"] == list(best.ci95) and confusion["per_class"] == best.per_class  # type: ignore[arg-type]
    assert confusion["bootstrap"]["resamples"] == 2000
    assert (confusion["descriptor"], confusion["transfer"], confusion["classifier"]) == (best.descriptor, best.transfer,
                                                                                         best.classifier)
    assert np.trace(confusion["matrix"]) == round(best.accuracy * 75)
    assert best.accuracy == pytest.approx(max(float(r["accuracy"]) for r in rows), abs=1e-6)


def test_name_lists() -> None:
    assert parse_names("all", list(TRANSFERS), canonical_transfer_name) == list(TRANSFERS)
    assert parse_names("gfk, SA,gfk", list(TRANSFERS), canonical_transfer_name) == ["gfk", "sa"]
    assert parse_names(None, ["none"], canonical_transfer_name) == ["none"]


# -- confidence intervals, per-class accuracy, one-pipeline evaluations ---------------------------------------------


def test_bootstrap_interval_brackets_the_accuracy_and_is_seeded() -> None:
    rng = np.random.default_rng(4)
    for n, p in ((5, 0.6), (45, 0.55), (45, 0.9), (300, 0.3)):
        correct = rng.random(n) < p
        low, high = bootstrap_ci(correct, seed=3)
        assert 0.0 <= low <= correct.mean() <= high <= 1.0 and low < high
        assert bootstrap_ci(correct, seed=3) == (low, high)  # deterministic for a seed
    correct = rng.random(200) < 0.5
    assert bootstrap_ci(correct, seed=1) != bootstrap_ci(correct, seed=2)  # fine-grained enough to differ by draw
    # every cloud right (or wrong): every resample has that accuracy
    assert bootstrap_ci(np.ones(45, dtype=bool)) == (1.0, 1.0)
    assert bootstrap_ci(np.zeros(7, dtype=bool)) == (0.0, 0.0)
    with pytest.raises(PipelineConfigError, match="at least one"):
        bootstrap_ci(np.zeros(0, dtype=bool))


def test_bootstrap_interval_shrinks_with_more_target_clouds_like_the_binomial() -> None:
    pattern = np.array([True, True, True, False, False])  # accuracy 0.6
    widths = {}
    for repeats in (4, 16, 64):
        correct = np.tile(pattern, repeats)
        low, high = bootstrap_ci(correct, resamples=4000, seed=0)
        widths[len(correct)] = high - low
        # the bootstrap of a mean of 0/1 values is the binomial: width ~ 2 x 1.96 sqrt(p (1 - p) / n)
        assert high - low == pytest.approx(2 * 1.96 * np.sqrt(0.24 / len(correct)), rel=0.2)
    assert widths[20] > widths[80] > widths[320]
    # four times the clouds halves the width
    assert widths[80] / widths[320] == pytest.approx(2.0, rel=0.2)


def test_every_cell_has_an_interval_and_per_class_accuracies_read_from_its_confusion(domains) -> None:  # type: ignore[no-untyped-def]
    source, ys, target, yt = domains
    evaluation = evaluate_features(source, ys, target, yt, transfers=["none", "gfk"], classifiers=["1nn", "svm-rbf"],
                                   transfer_params=PARAMS, seed=5)
    for r in evaluation.results:
        assert r.ci95 is not None and r.ci95[0] <= r.accuracy <= r.ci95[1]
        counts = r.confusion.sum(axis=1)
        assert set(r.per_class) == {label for label, n in zip(r.labels, counts, strict=True) if n}
        # weighted by the class sizes, the per-class accuracies give back the accuracy
        assert sum(r.per_class[label] * r.per_class_counts[label] for label in r.per_class) == pytest.approx(
            r.accuracy * r.n_scored)
        for i, label in enumerate(r.labels):
            if counts[i]:
                assert r.per_class[label] == r.confusion[i, i] / counts[i]
        payload = json.loads(json.dumps(r.to_dict()))
        assert payload["ci95"] == list(r.ci95) and payload["per_class"] == r.per_class
        assert payload["confusion"]["labels"] == list(r.labels) and payload["confusion"]["matrix"] == r.confusion.tolist()
    assert evaluation.to_json()["bootstrap"] == {"resamples": 2000, "level": 0.95, "seed": 5}
    again = evaluate_features(source, ys, target, yt, transfers=["none", "gfk"], classifiers=["1nn", "svm-rbf"],
                              transfer_params=PARAMS, seed=5)
    assert [r.ci95 for r in again.results] == [r.ci95 for r in evaluation.results]


def test_all_correct_predictions_give_a_zero_width_interval(domains) -> None:  # type: ignore[no-untyped-def]
    source, ys, _, _ = domains
    # the training clouds themselves as target: 1-NN finds each one at distance zero
    evaluation = evaluate_features({"esf": source["esf"]}, ys, {"esf": source["esf"][::7]}, ys[::7], transfers=["none"],
                                   classifiers=["1nn"])
    result = evaluation.results[0]
    assert result.accuracy == 1.0 and result.ci95 == (1.0, 1.0)
    assert set(result.per_class.values()) == {1.0}
    assert np.count_nonzero(result.confusion - np.diag(np.diag(result.confusion))) == 0


def test_one_pipeline_evaluation_is_one_cell_equal_to_the_trained_model(domains) -> None:  # type: ignore[no-untyped-def]
    source, ys, target, yt = domains
    config = make_config("tl-cmr-plus", descriptor="esf", classifier="3nn", check_descriptor=False,
                         transfer_params={"n_components": 8})
    evaluation = evaluate_config(config, source["esf"], ys, target["esf"], yt, seed=2)
    assert len(evaluation.results) == 1 and evaluation.mode == "cross-modal"
    result = evaluation.results[0]
    assert (result.pipeline, result.descriptor, result.transfer, result.classifier) == ("tl-cmr-plus", "esf", "gfk", "3nn")
    model = fit_recognizer(config, source["esf"], ys, target["esf"])
    predicted = np.array(model.predict_features(target["esf"]).labels)
    assert result.accuracy == pytest.approx(np.mean(predicted == yt))
    assert result.ci95 == bootstrap_ci(predicted == yt, seed=2)
    payload = evaluation.to_json()
    assert [r["pipeline"] for r in payload["results"]] == ["tl-cmr-plus"]
    assert {"descriptor", "transfer", "classifier", "pipeline", "accuracy", "n_scored", "ci95", "per_class",
            "confusion"} == set(payload["results"][0])
    # the labels of the target only score: shuffled, the predictions (column sums) stay
    shuffled = evaluate_config(config, source["esf"], ys, target["esf"], np.random.default_rng(1).permutation(yt))
    np.testing.assert_array_equal(shuffled.results[0].confusion.sum(axis=0), result.confusion.sum(axis=0))
    with pytest.raises(DatasetError, match="share no label"):
        evaluate_config(config, source["esf"], ys, target["esf"], np.full(len(yt), "zzz"))


def test_cross_validation_cells_have_intervals_over_the_pooled_folds() -> None:
    Xs, ys, _, _ = shifted_domains(3)
    labels = np.array([f"o{v}" for v in ys])
    evaluation = cross_validate_features({"esf": Xs}, labels, classifiers=["1nn"], folds=5, seed=1)
    result = evaluation.results[0]
    assert result.ci95 is not None and result.ci95[0] <= result.accuracy <= result.ci95[1]
    assert sum(result.per_class_counts.values()) == 600 and evaluation.bootstrap["seed"] == 1
