"""Fuzzing model files: a ModelError (or another RecognitionError) or a model that reproduces its scores, never a traceback.

Each example damages a small trained model's file: an array replaced (another shape, dtype or
values) or deleted, the JSON header's tree changed (a value replaced by any JSON value, a key
deleted), or the archive's bytes cut or overwritten. Loading must raise a typed error, or give a
recognizer whose scores of the file's probe descriptors are the recorded ones (what ``load_model``
promises); a cut file must be refused.

``VTAC_FUZZ_EXAMPLES`` sets the examples per test (default 100); ``bench/fuzz_files.py`` runs 10,000.
"""

from __future__ import annotations

import functools
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from recognition.errors import RecognitionError
from recognition.model_io import load_model, save_model
from recognition.pipeline import fit_recognizer, make_config
from tests.calibration.test_calibration_file_fuzz import json_values, mutate_tree
from tests.recognition.test_transfer import shifted_domains

EXAMPLES = int(os.environ.get("VTAC_FUZZ_EXAMPLES", "100"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
PIPELINES = ("cmr", "tl-cmr")


@functools.cache
def model_bytes(pipeline: str) -> bytes:
    """A small trained model's file: a CMR (3-NN) or a TL-CMR (PCA, linear SVM) on 16-dimensional descriptors."""
    Xs, ys, Xt, _ = shifted_domains(0, n_classes=3, ns_per=6, nt_per=4, D=16)
    if pipeline == "cmr":
        config = make_config("cmr", descriptor="esf", classifier="3nn")
        recognizer = fit_recognizer(config, Xs, [f"obj{v}" for v in ys])
    else:
        config = make_config("tl-cmr", descriptor="esf", transfer="pca", classifier="svm-lin",
                             transfer_params={"n_components": 4})
        recognizer = fit_recognizer(config, Xs, [f"obj{v}" for v in ys], Xt)
    with tempfile.TemporaryDirectory() as tmp:
        return save_model(recognizer, Path(tmp) / "model.npz").read_bytes()


def model_arrays(pipeline: str) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(model_bytes(pipeline)), allow_pickle=False) as archive:
        return {key: archive[key] for key in archive.files}


def load_outcome(data: bytes) -> Any:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.npz"
        path.write_bytes(data)
        try:
            recognizer = load_model(path)
        except RecognitionError as exc:
            assert str(path) in str(exc), f"the error does not name the file: {exc}"
            return exc
        stored = np.load(path, allow_pickle=False)
        with stored:
            check_X, check_scores = stored["check_X"], stored["check_scores"]
        np.testing.assert_allclose(recognizer.predict_features(check_X).scores, check_scores, rtol=1e-6, atol=1e-8)
        return recognizer


def saved(arrays: dict[str, np.ndarray]) -> bytes:
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return buffer.getvalue()


replacements = st.one_of(
    st.builds(lambda shape, kind: np.zeros(shape, dtype=kind), st.lists(st.integers(0, 40), max_size=3).map(tuple),
              st.sampled_from([np.float64, np.int64, np.uint8, np.bool_, np.complex128, "<U3"])),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=8).map(np.array),
    st.integers(-3, 40).map(np.array),
)


@FUZZ
@given(pipeline=st.sampled_from(PIPELINES),
       field=st.sampled_from(["X_source", "y_source", "X_target", "check_X", "check_scores", "meta"]),
       action=st.sampled_from(["replace", "delete", "perturb"]), value=replacements, row=st.integers(0, 2**16))
def test_model_array_damage(pipeline: str, field: str, action: str, value: np.ndarray, row: int) -> None:
    arrays = model_arrays(pipeline)
    if action == "delete":
        del arrays[field]
    elif action == "replace":
        arrays[field] = value
    elif arrays[field].size:
        flat = arrays[field].copy().reshape(-1)
        flat[row % flat.size] += 1  # one value changed by one unit (a descriptor, a label index, a header byte)
        arrays[field] = flat.reshape(arrays[field].shape)
    outcome = load_outcome(saved(arrays))
    event(f"{action} {field}: {'refused' if isinstance(outcome, RecognitionError) else 'loaded'}")


@FUZZ
@given(pipeline=st.sampled_from(PIPELINES), path=st.lists(st.integers(0, 2**16), min_size=1, max_size=5),
       action=st.sampled_from(["replace", "delete", "shorten"]), value=json_values)
def test_model_header_damage(pipeline: str, path: list[int], action: str, value: Any) -> None:
    arrays = model_arrays(pipeline)
    meta = json.loads(arrays["meta"].tobytes())
    arrays["meta"] = np.frombuffer(json.dumps(mutate_tree(meta, path, action, value)).encode(), dtype=np.uint8)
    outcome = load_outcome(saved(arrays))
    event(f"header {action}: {'refused' if isinstance(outcome, RecognitionError) else 'loaded'}")


@FUZZ
@given(pipeline=st.sampled_from(PIPELINES), kind=st.sampled_from(["cut", "overwrite"]),
       where=st.floats(0.0, 1.0, exclude_max=True), noise=st.binary(min_size=1, max_size=16))
def test_model_byte_damage(pipeline: str, kind: str, where: float, noise: bytes) -> None:
    data = model_bytes(pipeline)
    at = int(where * len(data))
    damaged = data[:at] if kind == "cut" else data[:at] + noise + data[at + len(noise):]
    outcome = load_outcome(damaged)
    event(f"{kind}: {'refused' if isinstance(outcome, RecognitionError) else 'loaded'}")
    if kind == "cut":
        assert isinstance(outcome, RecognitionError), "a cut model file was loaded"
