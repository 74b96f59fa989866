"""Model files: exact round trip, no code execution on load, typed errors for foreign and corrupt files."""

from __future__ import annotations

import io
import json
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest

from recognition.errors import ModelError, ModelVersionError
from recognition.model_io import load_model, read_model_header, save_model
from recognition.pipeline import Recognizer, fit_recognizer, make_config
from tests.recognition.test_transfer import shifted_domains


def trained(pipeline: str = "tl-cmr", transfer: str | None = "gfk", classifier: str = "svm-rbf") -> tuple[Recognizer, np.ndarray]:
    Xs, ys, Xt, _ = shifted_domains(0, n_classes=6, ns_per=15, nt_per=6, D=40)
    params = {"n_components": 8} if transfer not in (None, "none") else {}
    config = make_config(pipeline, descriptor="esf", transfer=transfer, classifier=classifier, transfer_params=params)
    return fit_recognizer(config, Xs, [f"obj{v}" for v in ys], Xt), Xt


def rewrite(path: Path, **replacements: np.ndarray) -> None:
    with np.load(path, allow_pickle=False) as archive:
        arrays = {key: archive[key] for key in archive.files}
    arrays.update(replacements)
    np.savez(path, **arrays)


def header_bytes(meta: dict) -> np.ndarray:
    return np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)


@pytest.mark.parametrize(
    ("pipeline", "transfer", "classifier"),
    [
        ("cmr", None, "5nn"),
        ("tl-cmr", "gfk", "svm-rbf"),
        ("tl-cmr", "tca", "svm-lin"),
        ("tl-cmr", "sa", "1nn"),
        ("tl-cmr", "pca", "3nn"),
    ],
)
def test_round_trip_reproduces_labels_and_scores(tmp_path: Path, pipeline: str, transfer: str | None, classifier: str) -> None:
    recognizer, Xt = trained(pipeline, transfer, classifier)
    path = save_model(recognizer, tmp_path / "model.npz")
    loaded = load_model(path)
    assert loaded.config == recognizer.config
    assert loaded.classes == recognizer.classes
    before, after = recognizer.predict_features(Xt), loaded.predict_features(Xt)
    assert after.labels == before.labels
    np.testing.assert_array_equal(after.scores, before.scores)


def test_file_is_plain_arrays_and_json(tmp_path: Path) -> None:
    recognizer, _ = trained()
    path = save_model(recognizer, tmp_path / "model.npz")
    with zipfile.ZipFile(path) as archive:
        assert sorted(archive.namelist()) == sorted(f"{k}.npy" for k in ("meta", "X_source", "y_source", "X_target", "check_X",
                                                                        "check_scores"))
    with np.load(path, allow_pickle=False) as archive:
        assert all(archive[k].dtype != object for k in archive.files)
    header = read_model_header(path)
    assert header["format"] == "vtac-model" and header["config"]["transfer"] == "gfk"
    assert header["classes"] == [f"obj{i}" for i in range(6)]
    assert header["n_source"] == 90 and header["n_target"] == 36 and header["descriptor_dim"] == 40
    from importlib.metadata import version

    assert header["software_version"] == version("vtac")


def test_model_from_another_version_is_refused(tmp_path: Path) -> None:
    recognizer, _ = trained()
    path = save_model(recognizer, tmp_path / "model.npz")
    meta = read_model_header(path)
    rewrite(path, meta=header_bytes({**meta, "software_version": "0.0.1"}))
    with pytest.raises(ModelVersionError, match="vtac 0.0.1"):
        load_model(path)
    rewrite(path, meta=header_bytes({**meta, "format_version": 99}))
    with pytest.raises(ModelVersionError, match="format version 99"):
        load_model(path)


def test_corrupt_and_foreign_files_are_model_errors(tmp_path: Path) -> None:
    recognizer, _ = trained()
    good = save_model(recognizer, tmp_path / "model.npz").read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good[: len(good) // 2])
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(np.random.default_rng(0).bytes(4096))
    bare = tmp_path / "bare.npy"
    np.save(bare, np.zeros(3))
    other = tmp_path / "other.npz"
    np.savez(other, weights=np.zeros(3))
    for path in (truncated, garbage, bare, other, tmp_path / "missing.npz"):
        with pytest.raises(ModelError):
            load_model(path)


class _Exploit:
    """Unpickling this would create a file: a model loader must never unpickle."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (Path.touch, (self.marker,))


def test_pickled_payloads_are_never_executed(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    raw = tmp_path / "raw-pickle.npz"
    raw.write_bytes(pickle.dumps(_Exploit(marker)))
    object_array = tmp_path / "object-array.npz"
    recognizer, _ = trained()
    save_model(recognizer, object_array)
    with np.load(object_array, allow_pickle=False) as archive:
        arrays = {key: archive[key] for key in archive.files}
    buffer = io.BytesIO()
    arrays["X_target"] = np.array([_Exploit(marker)], dtype=object)
    np.savez(buffer, **arrays)
    object_array.write_bytes(buffer.getvalue())
    for path in (raw, object_array):
        with pytest.raises(ModelError):
            load_model(path)
    assert not marker.exists()


def test_tampered_training_data_is_detected(tmp_path: Path) -> None:
    recognizer, _ = trained()
    path = save_model(recognizer, tmp_path / "model.npz")
    with np.load(path, allow_pickle=False) as archive:
        X_source = archive["X_source"].copy()
    X_source[::3] += 5.0
    rewrite(path, X_source=X_source)
    with pytest.raises(ModelError, match="does not reproduce"):
        load_model(path)


def test_inconsistent_shapes_are_detected(tmp_path: Path) -> None:
    recognizer, _ = trained()
    path = save_model(recognizer, tmp_path / "model.npz")
    rewrite(path, y_source=np.zeros(3, dtype=np.int64))
    with pytest.raises(ModelError, match="inconsistent"):
        load_model(path)


@pytest.mark.parametrize(("version", "shown"), [("1", "'1' (a str, not an integer)"), (True, "True"), (1.5, "1.5 (a float")])
def test_a_version_of_the_wrong_type_is_named(tmp_path: Path, version: object, shown: str) -> None:
    recognizer, _ = trained()
    path = save_model(recognizer, tmp_path / "model.npz")
    rewrite(path, meta=header_bytes({**read_model_header(path), "format_version": version}))
    with pytest.raises(ModelVersionError) as info:
        load_model(path)
    assert f"format version {shown}" in str(info.value)


def test_a_calibrated_file_names_its_unknown_score_and_one_without_the_name_refits_the_mapped_one(tmp_path: Path) -> None:
    recognizer, Xt = trained()
    recognizer.calibrate(unknown_space="truncated")
    path = save_model(recognizer, tmp_path / "model.npz")
    assert read_model_header(path)["unknown_space"] == "truncated"
    loaded = load_model(path)
    assert loaded.confidence.unknown_space == "truncated"
    np.testing.assert_allclose(loaded.predict_features(Xt).unknown, recognizer.predict_features(Xt).unknown)
    # A file written before the score had a name: calibrated with the mapped one, and its header says nothing.
    old = save_model(recognizer.calibrate(), tmp_path / "old.npz")
    meta = read_model_header(old)
    assert meta["unknown_space"] == "mapped"
    del meta["unknown_space"]
    rewrite(old, meta=header_bytes(meta))
    loaded = load_model(old)
    assert loaded.confidence.unknown_space == "mapped"
    np.testing.assert_allclose(loaded.predict_features(Xt).unknown, recognizer.predict_features(Xt).unknown)
    # Refitted with the truncated score instead, its probes would not reproduce: the name is what makes it load.
    rewrite(old, meta=header_bytes({**meta, "unknown_space": "truncated"}))
    with pytest.raises(ModelError, match="does not reproduce its recorded probabilities"):
        load_model(old)
    rewrite(old, meta=header_bytes({**meta, "unknown_space": "cosine"}))
    with pytest.raises(ModelError, match="unknown_space"):
        load_model(old)
