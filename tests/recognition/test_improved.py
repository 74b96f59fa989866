"""The tl-cmr-plus pipeline: registration, role-aware descriptors, SDM dimension, training, model files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from recognition import improved
from recognition.descriptors import DESCRIPTORS, DescriptorError, make_descriptor
from recognition.descriptors.modal import ModalDescriptor
from recognition.model_io import load_model, save_model
from recognition.pipeline import PIPELINES, PipelineConfig, describe, fit_recognizer, train
from tests.recognition.test_modality import look_at
from tests.recognition.test_pipeline import make_clouds
from tests.recognition.test_transfer import shifted_domains


def test_pipeline_and_descriptors_are_registered() -> None:
    assert PIPELINES["tl-cmr-plus"] is improved.PLUS and improved.PLUS.uses_target
    assert DESCRIPTORS["modal-clue"] is ModalDescriptor
    config = improved.plus_config()
    assert (config.type, config.descriptor, config.transfer) == ("tl-cmr-plus", "modal-clue", "gfk")
    assert PipelineConfig.from_dict(config.to_dict()) == config
    assert improved.PLUS.make_descriptor(config, "source").sensor == "camera"
    assert improved.PLUS.make_descriptor(config, "target").sensor == "skin"
    with pytest.raises(Exception, match="role"):
        improved.PLUS.make_descriptor(config, "test")


def test_a_modal_descriptor_without_a_sensor_refuses_rather_than_guessing() -> None:
    cloud = np.random.default_rng(0).uniform(0, 0.05, (200, 3))
    with pytest.raises(DescriptorError, match="sensor"):
        make_descriptor("modal-clue").compute(cloud)


def test_training_describes_each_role_with_its_own_sensor() -> None:
    clouds, labels = make_clouds("visual", 2, 0)
    tactile, _ = make_clouds("tactile", 2, 1)
    config = improved.plus_config(transfer_params={"n_components": 2})
    recognizer = train(clouds, labels, tactile, config=config, workers=1, calibrate=False)
    np.testing.assert_array_equal(recognizer.X_source, describe(config, clouds, "source"))
    np.testing.assert_array_equal(recognizer.X_target, describe(config, tactile, "target"))
    # the clouds to recognise are described as skin clouds
    np.testing.assert_array_equal(recognizer.describe(tactile[:2]), recognizer.X_target[:2])


def test_modal_descriptor_is_invariant_to_the_camera_pose() -> None:
    """The same visible points expressed in another camera frame (rotation + translation) describe the same."""
    clouds, _ = make_clouds("visual", 1, 3)
    cloud = clouds[0]
    angle = 0.7
    R = np.array([[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]])
    moved = cloud @ R.T + [0.05, -0.02, 0.1]
    desc = make_descriptor("modal-clue", sensor="camera", seed=1)
    # ESF's occupancy grid is axis-aligned: the up frame fixes only one axis, so compare loosely
    a, b = desc.compute(cloud), desc.compute(moved)
    other = desc.compute(make_clouds("visual", 1, 9, labels=("cylinder",))[0][0])
    assert np.linalg.norm(a - b) < 0.5 * np.linalg.norm(a - other)


def test_sdm_dimension_grows_with_shared_structure() -> None:
    rng = np.random.default_rng(0)
    shared = rng.normal(size=(8, 40))
    Zs = rng.normal(size=(80, 8)) @ shared + 0.01 * rng.normal(size=(80, 40))
    same = rng.normal(size=(80, 8)) @ shared + 0.01 * rng.normal(size=(80, 40))
    unrelated = rng.normal(size=(80, 40))
    # beyond the 8 shared directions each domain's next principal direction is its own noise
    values = improved.subspace_disagreement(Zs, same, 30)
    assert values[7] < 0.05 and values[8:].min() > 0.5  # the 8-d subspaces coincide, the 9th directions do not
    d = improved.sdm_dimension(Zs, same, max_d=30)
    assert 8 <= d < 30 and values[d] >= 0.99 > values[:d].max()  # the last d before full disagreement
    # one domain unrelated to the other: the disagreement is large from the first direction on
    assert improved.subspace_disagreement(Zs, unrelated, 3)[0] > 0.45
    # identical domains never disagree: the largest allowed dimension
    assert improved.sdm_dimension(Zs, Zs, max_d=30) == 30


def test_sdm_model_refits_identically_from_a_model_file(tmp_path: Path) -> None:
    Xs, ys, Xt, _ = shifted_domains(0, n_classes=6, ns_per=15, nt_per=6, D=40)
    config = improved.plus_config(descriptor="esf", transfer_params={"n_components": "sdm"})
    config = config.replace(descriptor_params={})
    recognizer = fit_recognizer(config, Xs, [f"obj{v}" for v in ys], Xt)
    assert isinstance(recognizer.feature_model.n_components_, int)
    loaded = load_model(save_model(recognizer, tmp_path / "m.npz"))
    assert loaded.config == recognizer.config
    np.testing.assert_array_equal(loaded.predict_features(Xt).scores, recognizer.predict_features(Xt).scores)


def camera_frame_clouds(per_class: int, seed: int) -> tuple[list[np.ndarray], list[str]]:
    """The synthetic visual clouds (world frame, +z up) as seen from cameras looking down at 40-70 degrees."""
    clouds, labels = make_clouds("visual", per_class, seed)
    rng = np.random.default_rng(seed)
    out = []
    for cloud in clouds:
        world = cloud - [0.5, 0.0, 0.7]
        el, az = np.radians(rng.uniform(40, 70)), rng.uniform(0, 2 * np.pi)
        eye = 0.7 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        out.append((world - eye) @ look_at(eye, np.zeros(3)).T)
    return out, labels


@pytest.mark.slow
def test_plus_trains_on_clouds_saves_reloads_and_recognises_identically(tmp_path: Path) -> None:
    visual, labels = camera_frame_clouds(8, 1)
    tactile, tactile_labels = make_clouds("tactile", 8, 2)
    config = improved.plus_config(classifier="1nn")
    recognizer = train(visual, labels, tactile, config=config, workers=1, calibrate=False)
    before = recognizer.predict(tactile)
    loaded = load_model(save_model(recognizer, tmp_path / "plus.npz"))
    after = loaded.predict(tactile)
    assert after.labels == before.labels
    np.testing.assert_array_equal(after.scores, before.scores)
    # recognising describes the clouds as target (skin) clouds, which differs from describing them as camera clouds
    np.testing.assert_array_equal(loaded.describe(tactile[:3]), describe(config, tactile[:3], "target"))
    assert not np.allclose(loaded.describe(tactile[:3]), describe(config, tactile[:3], "source"))
    assert set(after.labels) <= set(tactile_labels)


def test_the_modal_descriptors_keep_the_identity_caches_and_stores_recorded() -> None:
    from recognition.cache import estimator_identity

    # they moved to recognition.descriptors.modal; descriptor caches and feature stores made before stay valid
    assert estimator_identity(make_descriptor("modal-clue"))["class"] == "recognition.improved.ModalDescriptor"
    assert estimator_identity(make_descriptor("modal-concat"))["class"] == "recognition.improved.ModalConcat"
