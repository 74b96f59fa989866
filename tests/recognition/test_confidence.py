"""Calibrated probabilities, the anytime posterior's training data and the unknown-object score."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

from recognition.anytime import grid_indices, partial_descriptors, prefix_lengths, press_order
from recognition.composition import build_transfer_classifier
from recognition.confidence import ConfidenceModel, fit_temperature, softmax_probabilities
from recognition.errors import ModelError, PipelineConfigError
from recognition.metrics import auroc, expected_calibration_error
from recognition.pipeline import make_config

GUARD = Path(__file__).resolve().parents[1] / "fixtures" / "generalization-guard"


def test_the_grid_order_is_the_serpentine_of_vtac_explore() -> None:
    rows, cols = grid_indices((3, 2))  # 3 columns along x, 2 rows along y; vertex i * 2 + j at (x_i, y_j)
    order = press_order(rows, cols, "grid")
    assert [(int(rows[k]), int(cols[k])) for k in order] == [(0, 0), (0, 1), (0, 2), (1, 2), (1, 1), (1, 0)]


def test_the_active_order_starts_at_the_centre_and_spreads_before_it_fills_in() -> None:
    rows, cols = grid_indices((9, 9))
    order = press_order(rows, cols, "active")
    assert sorted(order.tolist()) == list(range(81))  # every vertex, once
    assert (int(rows[order[0]]), int(cols[order[0]])) == (4, 4)
    # The next four are the corners: as far from the centre and from each other as the grid allows.
    assert {(int(rows[k]), int(cols[k])) for k in order[1:5]} == {(0, 0), (0, 8), (8, 0), (8, 8)}
    # After 9 presses no vertex is more than 2 steps (Chebyshev) from a pressed one; the serpentine leaves 8.
    def worst_gap(first: np.ndarray) -> int:
        pressed = np.column_stack([rows[first], cols[first]])
        every = np.column_stack([rows, cols])
        return int(np.abs(every[:, None, :] - pressed[None, :, :]).max(axis=2).min(axis=1).max())

    assert worst_gap(order[:9]) <= 2
    assert worst_gap(press_order(rows, cols, "grid")[:9]) == 8
    with pytest.raises(PipelineConfigError, match="unknown strategy"):
        press_order(rows, cols, "spiral")


def test_expected_calibration_error_of_known_cases() -> None:
    p = np.tile([0.7, 0.3], (10, 1))  # confidence 0.7 on every row, class 0 predicted
    assert expected_calibration_error(p, np.zeros(10, dtype=int)) == pytest.approx(0.3)  # all right: |1.0 - 0.7|
    seven_right = np.array([0] * 7 + [1] * 3)
    assert expected_calibration_error(p, seven_right) == pytest.approx(0.0)  # 7 of 10 right at 0.7: calibrated
    truth = np.array([0] * 4 + [1] * 6)
    p_split = np.array([[0.95, 0.05]] * 4 + [[0.05, 0.95]] * 6)
    assert expected_calibration_error(p_split, truth) == pytest.approx(0.05)
    # A class the model lacks (-1) is wrong whatever it predicts.
    assert expected_calibration_error(p_split, np.full(10, -1)) == pytest.approx(0.95)


def test_auroc_is_the_rank_statistic() -> None:
    rng = np.random.default_rng(3)
    positive, negative = rng.normal(1.0, 1.0, 40), rng.normal(0.0, 1.0, 60)
    positive[:5] = negative[:5]  # ties count half
    expected = roc_auc_score(np.r_[np.ones(40), np.zeros(60)], np.r_[positive, negative])
    assert auroc(positive, negative) == pytest.approx(expected)


def _blobs(rng: np.random.Generator, centres: np.ndarray, per_class: int, spread: float) -> tuple[np.ndarray, np.ndarray]:
    X = np.vstack([c + spread * rng.normal(size=(per_class, centres.shape[1])) for c in centres])
    y = np.repeat([f"c{i}" for i in range(len(centres))], per_class)
    return X, y


def _fitted(rng: np.random.Generator, centres: np.ndarray, spread: float = 1.0) -> tuple[object, ConfidenceModel]:
    X, y = _blobs(rng, centres, 40, spread)
    model = build_transfer_classifier(make_config("touch-bridge", check_descriptor=False)).fit(X, y)
    confidence = ConfidenceModel().fit(model, X, y, np.arange(len(X)), np.ones(len(X)))
    return model, confidence


def test_calibrated_probabilities_keep_the_labels_and_are_calibrated_on_new_samples() -> None:
    rng = np.random.default_rng(0)
    centres = rng.normal(0.0, 1.6, (5, 4))  # overlapping classes: confidence must be well below 1 where they meet
    model, confidence = _fitted(rng, centres)
    X_new, y_new = _blobs(rng, centres, 200, 1.0)
    calibrated = confidence.predict(model, X_new)
    assert np.array_equal(model.classes_[calibrated.probabilities.argmax(axis=1)], model.predict(X_new))
    np.testing.assert_allclose(calibrated.probabilities.sum(axis=1), 1.0)
    truth = np.searchsorted(model.classes_, y_new)
    # About 70 % accuracy: probabilities near 1 (too sharp) or near 1/5 (too flat) would be off by 0.3 or more.
    assert expected_calibration_error(calibrated.probabilities, truth) < 0.1


def test_the_temperature_undoes_overconfident_scores() -> None:
    rng = np.random.default_rng(5)
    logits = rng.normal(0.0, 1.0, (4000, 6))
    truth = np.array([rng.choice(6, p=np.exp(row) / np.exp(row).sum()) for row in logits])  # calibrated at T = 1
    sharp = 5.0 * logits  # what an overconfident classifier says
    log_t = fit_temperature(sharp, truth)
    assert np.exp(log_t[0]) == pytest.approx(5.0, rel=0.1)
    before = expected_calibration_error(softmax_probabilities(sharp, 1.0), truth)
    after = expected_calibration_error(softmax_probabilities(sharp, np.exp(log_t[0])), truth)
    assert after < 0.03 < before / 3


def test_the_unknown_score_rejects_a_class_the_library_lacks_and_keeps_the_known_ones() -> None:
    rng = np.random.default_rng(1)
    centres = rng.normal(0.0, 6.0, (6, 4))
    model, confidence = _fitted(rng, centres[:5])
    X_known, _ = _blobs(rng, centres[:5], 60, 1.0)
    X_unknown, _ = _blobs(rng, centres[5:], 60, 1.0)
    known, unknown = confidence.predict(model, X_known), confidence.predict(model, X_unknown)
    assert auroc(unknown.unknown, known.unknown) > 0.95
    assert 0.88 <= 1.0 - known.rejected.mean() <= 1.0  # the threshold keeps about 95 % of known samples
    assert unknown.rejected.mean() > 0.8


def test_one_feature_the_library_holds_constant_does_not_make_a_known_object_unknown() -> None:
    # The skin's few contacts right above the table: a feature all but constant on the visual side (here feature 7 of
    # 30, spread 0.01 against 1 for the others) moved by 30 of its standard deviations in a tactile cloud of a known
    # object.
    rng = np.random.default_rng(2)
    centres = rng.normal(0.0, 6.0, (6, 30))
    centres[:, 7] = 0.0
    X, y = _blobs(rng, centres[:5], 40, 1.0)
    X[:, 7] *= 0.01
    model = build_transfer_classifier(make_config("touch-bridge", check_descriptor=False)).fit(X, y)
    groups, full = np.arange(len(X)), np.ones(len(X))
    truncated = ConfidenceModel(unknown_space="truncated").fit(model, X, y, groups, full)
    mapped = ConfidenceModel().fit(model, X, y, groups, full)
    assert mapped.unknown_space == "mapped"  # the default
    X_known, _ = _blobs(rng, centres[:5], 40, 1.0)
    X_known[:, 7] = X_known[:, 7] * 0.01 + 0.3
    X_unknown, _ = _blobs(rng, centres[5:], 60, 1.0)
    X_unknown[:, 7] *= 0.01
    assert truncated.predict(model, X_known).rejected.mean() < 0.2
    assert mapped.predict(model, X_known).rejected.mean() > 0.8  # the Euclidean distance: that one feature decides
    assert truncated.predict(model, X_unknown).rejected.mean() > 0.8  # an object unlike the library in many features
    # A feature's difference counts at most truncate_at standard deviations: a sample differing in that feature alone
    # lies at most 2 from its copy, however far the feature moved.
    copy = truncated.library_[:1].copy()
    copy[0, 7] += 1e6
    assert truncated._nearest(copy)[0] == pytest.approx(2.0)
    with pytest.raises(PipelineConfigError, match="unknown_space"):
        ConfidenceModel(unknown_space="cosine")


def test_partial_explorations_of_visual_clouds() -> None:
    from recognition.bridge import BRIDGE
    from recognition.evaluate import load_dataset_clouds, load_dataset_geometries

    clouds, labels, paths = load_dataset_clouds(GUARD / "visual")
    keep = [i for i, label in enumerate(labels) if label in ("big_cube", "strip")][:6]
    clouds, labels, paths = [clouds[i] for i in keep], [labels[i] for i in keep], [paths[i] for i in keep]
    geometries = load_dataset_geometries(paths)
    config = make_config("touch-bridge", descriptor_params={"grid_step": 0.01})
    descriptor = BRIDGE.make_descriptor(config, "source")
    presses = descriptor.presses(clouds[0], geometries[0])
    # Press by press, the same cloud the descriptor explores in one go.
    assert np.array_equal(presses.points, descriptor.touched(clouds[0], geometries[0]))
    assert presses.press.min() >= 0 and presses.press.max() < len(presses.vertices) == presses.shape[0] * presses.shape[1]
    partial = partial_descriptors(descriptor, clouds, labels, geometries, seed=4)
    assert len(partial) > len(clouds)
    assert set(partial.groups.tolist()) == set(range(len(clouds)))
    assert np.all((partial.fraction > 0) & (partial.fraction < 1))
    assert [labels[g] for g in partial.groups] == partial.y.tolist()
    assert set(partial.strategy.tolist()) == {0, 1} and np.all(partial.area == partial.cloud_area[partial.groups])
    # The planned area is the virtual grid's: vertices x step^2.
    assert partial.cloud_area[0] == pytest.approx(len(presses.vertices) * 0.01**2)
    # A partial exploration feels less of the object than the whole one: smaller touched area (feature 0, log m^2).
    full = np.array([descriptor.compute(c, g) for c, g in zip(clouds, geometries, strict=True)])
    assert np.all(partial.X[:, 0] <= full[partial.groups, 0] + 1e-9)
    assert np.any(partial.X[:, 0] < full[partial.groups, 0] - 0.1)


def test_prefix_lengths_are_within_the_grid() -> None:
    rng = np.random.default_rng(0)
    assert prefix_lengths(3, rng) == []
    for n in (4, 12, 112):
        lengths = prefix_lengths(n, rng)
        assert lengths and all(3 <= k <= n - 1 for k in lengths)


@pytest.fixture(scope="module")
def guard_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from vtac.cli import main

    path = tmp_path_factory.mktemp("model") / "guard.npz"
    assert main(["train", "--source", str(GUARD / "visual"), "--target", str(GUARD / "tactile"), "-o", str(path),
                 "--no-cache", "--quiet"]) == 0
    return path


def test_a_calibrated_model_file_gives_the_same_probabilities_after_loading(guard_model: Path) -> None:
    from recognition.evaluate import load_dataset_clouds, load_dataset_geometries
    from recognition.model_io import load_model, read_model_header

    assert read_model_header(guard_model)["calibrated"] is True
    recognizer = load_model(guard_model)
    assert recognizer.has_anytime and recognizer.partial_set is not None and len(recognizer.partial_set) > 72
    clouds, labels, paths = load_dataset_clouds(GUARD / "tactile")
    predictions = recognizer.predict(clouds, geometries=load_dataset_geometries(paths))
    rows = predictions.per_cloud()
    assert all(row["decision"] in (row["label"], "unknown") and 0 < row["confidence"] <= 1 for row in rows)
    # The anytime posterior is a distribution over the classes, and it depends on what the cell knows before it
    # presses: a third of a small grid or of a large one, the same contacts, are not the same evidence.
    X = recognizer.describe(clouds[:4], geometries=load_dataset_geometries(paths[:4]))
    small, large = recognizer.posterior(X, 0.3, 0.004, "active"), recognizer.posterior(X, 0.3, 0.04, "active")
    np.testing.assert_allclose(small.probabilities.sum(axis=1), 1.0)
    assert not np.allclose(small.probabilities, large.probabilities)
    with pytest.raises(PipelineConfigError, match="unknown strategy"):
        recognizer.posterior(X, 0.3, 0.004, "spiral")


def test_an_older_model_file_without_calibration_still_recognises(guard_model: Path, tmp_path: Path) -> None:
    from recognition.model_io import load_model, read_model_header, save_model

    recognizer = load_model(guard_model)
    recognizer.confidence = None  # what vtac train wrote before calibrated scores existed
    recognizer.partial_set = None
    old = save_model(recognizer, tmp_path / "old.npz")
    assert read_model_header(old)["calibrated"] is False
    with np.load(old) as archive:
        assert "partial_X" not in archive.files
    loaded = load_model(old)
    assert loaded.confidence is None and not loaded.has_anytime
    assert "confidence" not in loaded.predict_features(loaded.X_source[:1]).per_cloud()[0]


def test_a_calibrated_file_with_tampered_partial_explorations_is_refused(guard_model: Path, tmp_path: Path) -> None:
    from recognition.model_io import load_model

    with np.load(guard_model) as archive:
        arrays = {key: archive[key] for key in archive.files}
    arrays["partial_fraction"] = arrays["partial_fraction"] * 0.5  # other shares of the grid: other temperatures
    np.savez(tmp_path / "tampered.npz", **arrays)
    with pytest.raises(ModelError, match="calibration does not reproduce"):
        load_model(tmp_path / "tampered.npz")
    del arrays["partial_groups"]
    np.savez(tmp_path / "cut.npz", **arrays)
    with pytest.raises(ModelError, match="without partial_groups"):
        load_model(tmp_path / "cut.npz")


def test_evaluate_reports_the_calibration_error_and_the_open_set(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from vtac.cli import main

    classes = sorted(p.name for p in (GUARD / "visual").iterdir() if p.is_dir())
    withheld = classes[:3]
    source = tmp_path / "visual"
    source.mkdir()
    for name in classes[3:]:
        (source / name).symlink_to(GUARD / "visual" / name)
    assert main(["evaluate", "--source", str(source), "--target", str(GUARD / "tactile"), "--json", "--no-cache",
                 "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert 0.0 <= out["calibration"]["ece"] <= 1.0
    open_set = out["open_set"]
    assert open_set["unknown_labels"] == withheld and open_set["n_unknown"] == 3 and open_set["n_known"] == 9
    assert 0.5 < open_set["auroc"] <= 1.0
    # Rejecting a known object is an error: the known accuracy cannot exceed the closed-set accuracy.
    assert open_set["known_accuracy"] <= out["results"][0]["accuracy"] + 1e-12
    assert 0.0 <= open_set["unknown_rejected"] <= 1.0
    assert main(["evaluate", "--source", str(GUARD / "visual"), "--target", str(GUARD / "tactile"), "--json", "--no-cache",
                 "--quiet"]) == 0
    closed = json.loads(capsys.readouterr().out)
    assert "open_set" not in closed and "calibration" in closed
