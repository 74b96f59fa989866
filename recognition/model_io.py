"""Model files: a trained pipeline as one ``.npz`` archive of plain arrays plus a JSON header.

Loading never executes code from the file: the archive is read with
``numpy.load(allow_pickle=False)`` and holds only numeric arrays and one UTF-8
JSON document. Fitted scikit-learn estimators cannot be stored that way, so
the file keeps what rebuilds them exactly, and loading refits:

``meta`` (uint8, UTF-8 JSON)
    ``format`` ("vtac-model"), ``format_version``, ``software_version``
    (``importlib.metadata.version("vtac")`` at save time), ``config``
    (:class:`~recognition.composition.PipelineConfig` as a dict), ``classes``,
    ``n_source``, ``n_target``, ``descriptor_dim``, ``created`` (UTC, ISO 8601).
``X_source`` (float64, n_source x dim), ``y_source`` (int64 indices into ``classes``)
    The training descriptors and labels.
``X_target`` (float64, n_target x dim)
    The unlabelled target descriptors the transfer was fitted on (0 rows for CMR).
``partial_X`` (float64), ``partial_y`` (int64), ``partial_groups`` (int64), ``partial_fraction`` (float64)
    Present when the header says ``"calibrated": true``: the partial virtual explorations the anytime
    posterior was fitted on (0 rows for a pipeline without them), refitted on load with the
    calibrated probabilities and the unknown-object score (:meth:`~recognition.pipeline.Recognizer.calibrate`);
    ``check_probabilities`` (float64) the calibrated probabilities and P(unknown) of the probes at save time,
    ``check_posterior`` their anytime posterior and P(unknown) at 30 % of the grid; the refit must reproduce both.
    A file without them (written before calibration existed) loads and recognises, uncalibrated.
    The header's ``unknown_space`` names the unknown score's distance the probes were checked with
    (:data:`recognition.confidence.UNKNOWN_SPACES`; a calibrated file without it holds ``"mapped"``).
``check_X`` (float64), ``check_scores`` (float64, n_check x n_classes)
    Up to 32 probe descriptors and the per-class scores the model gave them
    when saved. Every fitting step (SVD/eigh-based transfers, libsvm, k-NN) is
    deterministic, so the refit on load must reproduce these scores; if it does
    not (a changed numerical library, a tampered file), loading fails instead
    of silently recognising differently.

A file written by another software version or format version raises
:class:`~recognition.errors.ModelVersionError`; anything unreadable or
inconsistent raises :class:`~recognition.errors.ModelError`.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
import zlib
from datetime import datetime, timezone
from pathlib import Path
from tokenize import TokenError
from typing import Any

import numpy as np

from outputs import atomic_write_bytes
from recognition.anytime import PartialSet
from recognition.cache import software_version
from recognition.composition import PipelineConfig, make_config_descriptor, make_equalizer
from recognition.errors import ModelError, ModelVersionError, RecognitionError
from recognition.pipeline import Recognizer, fit_recognizer

MODEL_FORMAT = "vtac-model"
MODEL_FORMAT_VERSION = 1
_CHECK_ROWS = 32
_REQUIRED = ("meta", "X_source", "y_source", "X_target", "check_X", "check_scores")


def save_model(recognizer: Recognizer, path: str | os.PathLike[str], *, overwrite: bool = True) -> Path:
    """Write ``recognizer`` to ``path`` atomically (:func:`outputs.atomic_write_bytes`), over a file only with ``overwrite``."""
    path = Path(path)
    classes = list(recognizer.classes)
    index = {c: i for i, c in enumerate(classes)}
    X_target = recognizer.X_target if recognizer.X_target is not None else np.zeros((0, recognizer.X_source.shape[1]))
    probe_pool = X_target if len(X_target) else recognizer.X_source
    check_X = np.ascontiguousarray(probe_pool[:_CHECK_ROWS], dtype=np.float64)
    meta = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "software_version": software_version(),
        "config": recognizer.config.to_dict(),
        "classes": classes,
        "n_source": int(len(recognizer.X_source)),
        "n_target": int(len(X_target)),
        "descriptor_dim": int(recognizer.X_source.shape[1]),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "calibrated": recognizer.confidence is not None,
    }
    if recognizer.confidence is not None:
        meta["unknown_space"] = recognizer.confidence.unknown_space
    try:
        meta_bytes = json.dumps(meta, sort_keys=True).encode("utf-8")
    except TypeError as exc:
        raise ModelError(f"the pipeline configuration is not JSON-serialisable: {exc}") from None
    arrays: dict[str, np.ndarray] = {
        "meta": np.frombuffer(meta_bytes, dtype=np.uint8),
        "X_source": np.ascontiguousarray(recognizer.X_source, dtype=np.float64),
        "y_source": np.asarray([index[str(v)] for v in recognizer.y_source], dtype=np.int64),
        "X_target": np.ascontiguousarray(X_target, dtype=np.float64),
        "check_X": check_X,
        "check_scores": recognizer.feature_model.scores(check_X),
    }
    if recognizer.confidence is not None:
        arrays.update(_partial_arrays(recognizer, index))
        arrays.update(_check_confidence(recognizer, check_X))
    buffer = io.BytesIO()
    np.savez_compressed(buffer, allow_pickle=False, **arrays)
    atomic_write_bytes(path, buffer.getvalue(), overwrite=overwrite)
    return path


_PARTIAL = ("partial_X", "partial_y", "partial_groups", "partial_fraction", "partial_area", "partial_strategy",
            "partial_cloud_area", "check_probabilities", "check_posterior")
#: the share of the grid pressed the probes' anytime posterior is checked at
_CHECK_FRACTION = 0.3
_CHECK_AREA = 0.01  # m^2: a 10 x 10 cm grid


def _check_confidence(recognizer: Recognizer, check_X: np.ndarray) -> dict[str, np.ndarray]:
    """The probes' calibrated probabilities, and their anytime posterior and P(unknown) at a third of the grid."""
    confidence, model = recognizer.confidence, recognizer.feature_model
    full = confidence.predict(model, check_X)
    partial = confidence.predict(model, check_X, _CHECK_FRACTION, anytime=True, area=_CHECK_AREA, strategy=1)
    return {
        "check_probabilities": np.column_stack([full.probabilities, full.unknown]),
        "check_posterior": np.column_stack([partial.probabilities, partial.unknown]),
    }


def _partial_arrays(recognizer: Recognizer, index: dict[str, int]) -> dict[str, np.ndarray]:
    partial = recognizer.partial_set
    dim = recognizer.X_source.shape[1]
    if partial is None:
        return {"partial_X": np.zeros((0, dim)), "partial_y": np.zeros(0, np.int64),
                "partial_groups": np.zeros(0, np.int64), "partial_fraction": np.zeros(0), "partial_area": np.zeros(0),
                "partial_strategy": np.zeros(0, np.int64), "partial_cloud_area": np.zeros(0)}
    return {
        "partial_X": np.ascontiguousarray(partial.X, dtype=np.float64),
        "partial_y": np.asarray([index[str(v)] for v in partial.y], dtype=np.int64),
        "partial_groups": np.asarray(partial.groups, dtype=np.int64),
        "partial_fraction": np.asarray(partial.fraction, dtype=np.float64),
        "partial_area": np.asarray(partial.area, dtype=np.float64),
        "partial_strategy": np.asarray(partial.strategy, dtype=np.int64),
        "partial_cloud_area": np.asarray(partial.cloud_area, dtype=np.float64),
    }


def read_model_header(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The JSON header of a model file, without refitting."""
    return _read(Path(path))[0]


def _read(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    if not path.is_file():
        raise ModelError(f"{path}: no such model file")
    try:
        archive = np.load(path, allow_pickle=False)
        if not isinstance(archive, np.lib.npyio.NpzFile):
            raise ModelError(f"{path}: not a vtac model (a bare array, not an archive)")
        with archive:
            missing = [key for key in _REQUIRED if key not in archive.files]
            if missing:
                raise ModelError(f"{path}: not a vtac model (missing {', '.join(missing)})")
            arrays = {key: archive[key] for key in _REQUIRED}
            arrays.update({key: archive[key] for key in _PARTIAL if key in archive.files})
    except ModelError:
        raise
    # A damaged archive fails in zipfile or zlib: BadZipFile, an unknown compression method
    # (NotImplementedError), a flag read as encryption (RuntimeError), a cut stream (EOFError, zlib.error);
    # a damaged member header in numpy's parser of it as Python (SyntaxError, TokenError).
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError, zlib.error, NotImplementedError, RuntimeError,
            SyntaxError, TokenError) as exc:
        raise ModelError(f"{path}: corrupt or not a vtac model file ({exc})") from None
    if arrays["meta"].dtype != np.uint8 or arrays["meta"].ndim != 1:
        raise ModelError(f"{path}: corrupt model header (an array of {arrays['meta'].dtype}, not of UTF-8 bytes)")
    try:
        meta = json.loads(arrays["meta"].tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{path}: corrupt model header ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != MODEL_FORMAT:
        raise ModelError(f"{path}: not a vtac model file")
    return meta, arrays


def _config(data: Any) -> PipelineConfig:
    """The header's pipeline configuration, its field types checked (the file is not trusted)."""
    if not isinstance(data, dict):
        raise ModelError(f"the pipeline configuration is a {type(data).__name__}, not an object")
    config = PipelineConfig.from_dict(data)
    for name in ("type", "descriptor", "transfer", "classifier"):
        if not isinstance(getattr(config, name), str):
            raise ModelError(f"pipeline {name} is {getattr(config, name)!r}, not a name")
    if not isinstance(config.equalize, bool):
        raise ModelError(f"pipeline equalize is {config.equalize!r}, not true or false")
    for name in ("equalizer_params", "descriptor_params", "transfer_params", "classifier_params"):
        if not isinstance(getattr(config, name), dict):
            raise ModelError(f"pipeline {name} is {getattr(config, name)!r}, not an object")
    return config


def load_model(path: str | os.PathLike[str]) -> Recognizer:
    """Read a model file and rebuild its :class:`~recognition.pipeline.Recognizer`.

    Raises
    ------
    ModelVersionError
        If the file was written by another vtac version or model format version.
    ModelError
        If the file is missing, corrupt, inconsistent, or its refit does not
        reproduce the scores recorded at save time.
    """
    path = Path(path)
    meta, arrays = _read(path)
    version = meta.get("format_version")
    if isinstance(version, bool) or version != MODEL_FORMAT_VERSION:  # True == 1 in Python
        given = f"{version!r} (a {type(version).__name__}, not an integer)" if not isinstance(version, int) else str(version)
        raise ModelVersionError(f"{path}: model format version {given} is not the supported {MODEL_FORMAT_VERSION}")
    if meta.get("software_version") != software_version():
        raise ModelVersionError(
            f"{path}: model written by vtac {meta.get('software_version')}, this is vtac {software_version()}; retrain it"
        )
    try:
        config = _config(meta["config"])
        classes = [str(c) for c in meta["classes"]]
        for name in ("X_source", "X_target", "check_X", "check_scores"):
            if not np.issubdtype(arrays[name].dtype, np.floating):  # complex or text values would be cast silently
                raise ModelError(f"{name} holds {arrays[name].dtype} values, not real numbers")
        X_source = np.asarray(arrays["X_source"], dtype=np.float64)
        y_index = np.asarray(arrays["y_source"])
        X_target = np.asarray(arrays["X_target"], dtype=np.float64)
        check_X, check_scores = arrays["check_X"], arrays["check_scores"]
        consistent = (
            X_source.ndim == 2
            and X_source.shape == (meta["n_source"], meta["descriptor_dim"])
            and X_target.ndim == 2
            and X_target.shape == (meta["n_target"], meta["descriptor_dim"])
            and y_index.shape == (len(X_source),)
            and np.issubdtype(y_index.dtype, np.integer)
            and (len(y_index) == 0 or (0 <= y_index.min() and y_index.max() < len(classes)))
            and check_X.ndim == 2
            and check_X.shape[1] == X_source.shape[1]
            and check_scores.ndim == 2
            and check_scores.shape[0] == check_X.shape[0]
            and np.isfinite(X_source).all()
            and np.isfinite(X_target).all()
            and np.isfinite(check_X).all()
        )
    except (KeyError, TypeError, ValueError, RecognitionError) as exc:
        raise ModelError(f"{path}: inconsistent model file ({exc})") from None
    if not consistent:
        raise ModelError(f"{path}: inconsistent model file (array shapes do not match the header)")
    y_source = np.asarray(classes)[y_index]
    try:
        recognizer = fit_recognizer(config, X_source, y_source, X_target if len(X_target) else None)
        # What recognition will build from the file: refused now rather than at the first cloud.
        make_equalizer(config)
        make_config_descriptor(config)
    except (RecognitionError, ValueError, TypeError) as exc:  # scikit-learn refuses bad parameters with both
        raise ModelError(f"{path}: cannot rebuild the model ({exc})") from None
    if list(recognizer.classes) != classes:
        raise ModelError(f"{path}: rebuilt classes {list(recognizer.classes)} differ from the recorded {classes}")
    scores = recognizer.feature_model.scores(check_X)
    scale = max(1.0, float(np.abs(check_scores).max(initial=0.0)))
    if scores.shape != check_scores.shape or not np.allclose(scores, check_scores, rtol=1e-6, atol=1e-8 * scale):
        raise ModelError(f"{path}: the rebuilt model does not reproduce its recorded scores (corrupt file or changed libraries)")
    if meta.get("calibrated") is True:
        # Files written before the truncated unknown score hold the mapped one, and their probes were checked with it.
        _recalibrate(path, recognizer, arrays, classes, str(meta.get("unknown_space", "mapped")))
    return recognizer


def _recalibrate(path: Path, recognizer: Recognizer, arrays: dict[str, np.ndarray], classes: list[str],
                 unknown_space: str) -> None:
    """Refit the confidence model of a calibrated file and check it gives the recorded probabilities."""
    missing = [key for key in _PARTIAL if key not in arrays]
    if missing:
        raise ModelError(f"{path}: a calibrated model without {', '.join(missing)}")
    try:
        X = np.asarray(arrays["partial_X"], dtype=np.float64)
        y_index = np.asarray(arrays["partial_y"])
        groups = np.asarray(arrays["partial_groups"])
        fraction = np.asarray(arrays["partial_fraction"], dtype=np.float64)
        area = np.asarray(arrays["partial_area"], dtype=np.float64)
        strategy = np.asarray(arrays["partial_strategy"])
        cloud_area = np.asarray(arrays["partial_cloud_area"], dtype=np.float64)
        n = len(y_index)
        consistent = (
            np.issubdtype(arrays["partial_X"].dtype, np.floating) and X.ndim == 2 and X.shape == (n, recognizer.X_source.shape[1])
            and np.isfinite(X).all() and np.issubdtype(y_index.dtype, np.integer) and np.issubdtype(groups.dtype, np.integer)
            and groups.shape == (n,) and fraction.shape == (n,) and area.shape == (n,) and strategy.shape == (n,)
            and np.issubdtype(strategy.dtype, np.integer) and (n == 0 or cloud_area.shape == (len(recognizer.X_source),))
            and (n == 0 or (np.isfinite(area).all() and area.min() > 0 and strategy.min() >= 0 and strategy.max() <= 1
                            and not (cloud_area <= 0).any())) and (n == 0 or (
                0 <= y_index.min() and y_index.max() < len(classes) and 0 <= groups.min()
                and groups.max() < len(recognizer.X_source) and 0 < fraction.min() and fraction.max() <= 1.0))
        )
        if not consistent:
            raise ModelError(f"{path}: inconsistent partial explorations (shapes or values do not match the model)")
        partial = PartialSet(X, np.asarray(classes)[y_index], groups.astype(np.int64), fraction, area,
                             strategy.astype(np.int64), cloud_area) if n else None
        recognizer.calibrate(partial, unknown_space)
    except (RecognitionError, ValueError, TypeError) as exc:
        if isinstance(exc, ModelError):
            raise
        raise ModelError(f"{path}: cannot rebuild the calibration ({exc})") from None
    for name, values in _check_confidence(recognizer, arrays["check_X"]).items():
        recorded = arrays[name]
        if values.shape != recorded.shape or not np.allclose(values, recorded, rtol=1e-6, atol=1e-9):
            raise ModelError(f"{path}: the rebuilt calibration does not reproduce its recorded probabilities")
