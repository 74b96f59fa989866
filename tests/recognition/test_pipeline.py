"""Named pipelines, training from clouds in memory, the Recognizer."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from recognition.clouds import write_cloud
from recognition.composition import TransferClassifier, build_transfer_classifier
from recognition.errors import PipelineConfigError, UnknownNameError
from recognition.pipeline import (
    PIPELINES,
    NamedPipeline,
    PipelineConfig,
    Predictions,
    Recognizer,
    fit_recognizer,
    make_config,
    register_pipeline,
    train,
)
from tests.recognition.test_transfer import shifted_domains

# -- synthetic objects: footprint + height, seen densely by a camera or sparsely by a tactile skin -------------


def _rectangle(w: float, d: float) -> Callable[[np.ndarray], np.ndarray]:
    return lambda xy: (np.abs(xy[:, 0]) <= w / 2) & (np.abs(xy[:, 1]) <= d / 2)


def _disk(r: float) -> Callable[[np.ndarray], np.ndarray]:
    return lambda xy: np.hypot(xy[:, 0], xy[:, 1]) <= r


def _l_shape(a: float, t: float) -> Callable[[np.ndarray], np.ndarray]:
    def inside(xy: np.ndarray) -> np.ndarray:
        x, y = xy[:, 0] + a / 2, xy[:, 1] + a / 2
        in_square = (x >= 0) & (x <= a) & (y >= 0) & (y <= a)
        return in_square & ((x <= t) | (y <= t))

    return inside


#: label -> (footprint membership, half-extent of the footprint's bounding box (m), height (m))
OBJECTS: dict[str, tuple[Callable[[np.ndarray], np.ndarray], float, float]] = {
    "box": (_rectangle(0.05, 0.05), 0.025, 0.07),
    "plate": (_rectangle(0.11, 0.07), 0.055, 0.025),
    "cylinder": (_disk(0.035), 0.035, 0.09),
    "ell": (_l_shape(0.09, 0.035), 0.045, 0.04),
}


def _rotate_z(points: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return points @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T


def visual_cloud(label: str, rng: np.random.Generator, n: int = 1500) -> np.ndarray:
    """Dense noisy view from above and one side: the top surface and the walls facing the camera."""
    inside, half, height = OBJECTS[label]
    candidates = rng.uniform(-half, half, size=(20 * n, 2))
    footprint = candidates[inside(candidates)]
    top = np.column_stack([footprint[: n // 2], np.full(min(n // 2, len(footprint)), height)])
    # walls: footprint points with an outside neighbour in the camera's (+x) direction
    step = 0.004
    edge = footprint[~inside(footprint + [step, 0.0])][: n // 2]
    walls = np.column_stack([edge, rng.uniform(0.0, height, len(edge))])
    cloud = np.vstack([top, walls])
    cloud = _rotate_z(cloud, rng.uniform(0, 2 * np.pi)) + rng.normal(scale=0.001, size=cloud.shape)
    return cloud + [0.5, 0.0, 0.7]


def tactile_cloud(label: str, rng: np.random.Generator, pitch: float = 0.05 / 6) -> np.ndarray:
    """Sparse contacts: a grid of skin-module positions over the top surface."""
    inside, half, height = OBJECTS[label]
    offset = rng.uniform(0, pitch, 2)
    axis = np.arange(-half - pitch, half + pitch, pitch)
    grid = np.stack(np.meshgrid(axis, axis), axis=-1).reshape(-1, 2) + offset
    grid = _rotate_z(np.column_stack([grid, np.zeros(len(grid))]), rng.uniform(0, 2 * np.pi))[:, :2]
    contacts = grid[inside(grid)]
    cloud = np.column_stack([contacts, np.full(len(contacts), height)])
    return cloud + rng.normal(scale=0.0005, size=cloud.shape) + [0.6, 0.1, 0.0]


def make_clouds(
    kind: str, per_class: int, seed: int, labels: tuple[str, ...] = tuple(OBJECTS)
) -> tuple[list[np.ndarray], list[str]]:
    rng = np.random.default_rng(seed)
    make = visual_cloud if kind == "visual" else tactile_cloud
    clouds, names = [], []
    for label in labels:
        for _ in range(per_class):
            clouds.append(make(label, rng))
            names.append(label)
    return clouds, names


def write_dataset(root: Path, kind: str, per_class: int, seed: int, labels: tuple[str, ...] = tuple(OBJECTS)) -> Path:
    clouds, names = make_clouds(kind, per_class, seed, labels)
    counters: dict[str, int] = {}
    for cloud, label in zip(clouds, names, strict=True):
        index = counters.get(label, 0)
        counters[label] = index + 1
        write_cloud(root / label / f"{index:03d}.pcd", cloud)
    return root


# -- tests -----------------------------------------------------------------------------------------------------


def test_registry_holds_both_seed_pipelines_with_their_defaults() -> None:
    assert {"cmr", "tl-cmr"} <= set(PIPELINES)
    assert not PIPELINES["cmr"].uses_target and PIPELINES["tl-cmr"].uses_target
    cmr = make_config("cmr", descriptor="esf")
    assert (cmr.type, cmr.transfer, cmr.classifier) == ("cmr", "none", "5nn")
    tl = make_config("tl-cmr", descriptor="esf", classifier="3-NN")
    assert (tl.type, tl.transfer, tl.classifier) == ("tl-cmr", "gfk", "3nn")
    assert PipelineConfig.from_dict(json.loads(json.dumps(tl.to_dict()))) == tl


def test_bad_configurations_are_typed_errors() -> None:
    with pytest.raises(PipelineConfigError, match="does not take transfer 'gfk'"):
        make_config("cmr", descriptor="esf", transfer="gfk")
    with pytest.raises(UnknownNameError, match="pipeline"):
        make_config("tl-cmr-turbo", descriptor="esf")
    with pytest.raises(UnknownNameError, match="descriptor"):
        make_config("cmr", descriptor="sift")
    with pytest.raises(PipelineConfigError, match="unknown pipeline configuration keys"):
        PipelineConfig.from_dict({"type": "cmr", "colour": "red"})


def test_tl_cmr_needs_target_descriptors() -> None:
    Xs, ys, _, _ = shifted_domains(0)
    with pytest.raises(PipelineConfigError, match="needs target"):
        fit_recognizer(make_config("tl-cmr", descriptor="esf"), Xs, ys, None)


def test_transfer_lifts_tl_cmr_above_cmr_on_shifted_descriptors() -> None:
    Xs, ys, Xt, yt = shifted_domains(0)
    labels = np.array([f"object-{v}" for v in ys])
    truth = np.array([f"object-{v}" for v in yt])
    cmr = fit_recognizer(make_config("cmr", descriptor="esf", classifier="1nn"), Xs, labels, Xt)
    assert cmr.X_target is None  # a source-only pipeline ignores the target
    tl_config = make_config("tl-cmr", descriptor="esf", classifier="1nn", transfer_params={"n_components": 8})
    tl = fit_recognizer(tl_config, Xs, labels, Xt)
    cmr_accuracy = np.mean(np.array(cmr.predict_features(Xt).labels) == truth)
    tl_accuracy = np.mean(np.array(tl.predict_features(Xt).labels) == truth)
    assert tl_accuracy > cmr_accuracy + 0.4


def test_predictions_carry_labels_and_per_class_scores() -> None:
    Xs, ys, Xt, _ = shifted_domains(1)
    labels = [f"object-{v:02d}" for v in ys]
    recognizer = fit_recognizer(make_config("tl-cmr", descriptor="esf", transfer="sa", classifier="svm-rbf",
                                            transfer_params={"n_components": 8}), Xs, labels, Xt)
    out = recognizer.predict_features(Xt[:4])
    assert isinstance(out, Predictions)
    assert out.classes == tuple(sorted(set(labels)))
    assert out.scores.shape == (4, 15)
    assert [out.classes[i] for i in np.argmax(out.scores, axis=1)] == list(out.labels)
    rows = json.loads(json.dumps(out.per_cloud()))
    assert rows[0]["label"] == out.labels[0] and set(rows[0]["scores"]) == set(out.classes)
    with pytest.raises(PipelineConfigError, match=r"shape \(n, 120\)"):
        recognizer.predict_features(Xt[:, :10])


def test_a_new_named_pipeline_is_one_registry_entry() -> None:
    # e.g. a later pipeline that always uses per-domain scaling and a linear SVM on top of any transfer
    def build(config: PipelineConfig) -> TransferClassifier:
        model = build_transfer_classifier(config)
        model.transfer.set_params(scaling="domain")
        return model

    entry = NamedPipeline("tl-cmr-test", "test pipeline", True, {"descriptor": "esf", "transfer": "pca", "classifier": "svm-lin"},
                          build)
    register_pipeline(entry)
    try:
        Xs, ys, Xt, _ = shifted_domains(2)
        config = make_config("tl-cmr-test", transfer_params={"n_components": 8})
        recognizer = fit_recognizer(config, Xs, ys.astype(str), Xt)
        assert recognizer.feature_model.transfer_.scaling == "domain"  # type: ignore[attr-defined]
        assert recognizer.config.type == "tl-cmr-test"
    finally:
        del PIPELINES["tl-cmr-test"]


def test_train_from_clouds_in_memory_without_equalization() -> None:
    source, labels = make_clouds("visual", 6, seed=0)
    target, _ = make_clouds("tactile", 5, seed=1)
    config = make_config("tl-cmr", descriptor="esf", transfer="gfk", classifier="1nn", equalize=False,
                         descriptor_params={"n_triples": 4000}, transfer_params={"n_components": 5})
    recognizer = train(source, labels, target, config=config)
    assert isinstance(recognizer, Recognizer)
    assert recognizer.X_source.shape == (24, 640) and recognizer.X_target is not None and recognizer.X_target.shape == (20, 640)
    again, _ = make_clouds("visual", 2, seed=7)
    out = recognizer.predict(again)
    assert len(out.labels) == 8 and set(out.labels) <= set(labels)
    # monomodal sanity: new visual views of the same objects are recognised by a source-only model
    cmr = train(source, labels, config=config.replace(type="cmr", transfer="none", transfer_params={}))
    accuracy = np.mean(np.array(cmr.predict(again).labels) == np.repeat(list(OBJECTS), 2))
    assert accuracy >= 0.75


def test_train_with_the_equalizer() -> None:
    pytest.importorskip("recognition.equalize")
    source, labels = make_clouds("visual", 3, seed=3, labels=("box", "plate"))
    target, _ = make_clouds("tactile", 3, seed=4, labels=("box", "plate"))
    config = make_config("tl-cmr", descriptor="esf", transfer="sa", classifier="1nn", equalize=True,
                         descriptor_params={"n_triples": 2000}, transfer_params={"n_components": 2})
    recognizer = train(source, labels, target, config=config)
    assert len(recognizer.predict(target[:2]).labels) == 2
