"""Fuzzing calibration files and force recordings: a typed error or a consistent calibration, never a traceback.

Calibration (JSON): a fitted calibration is damaged, in its tree (a value replaced by any JSON value,
a key deleted, a list shortened) or in its text (cut, bytes overwritten). Loading must raise a
:class:`~calibration.errors.CalibrationError` or give a calibration every consumer can use: finite
forces from a frame of counts, finite module positions, a summary, and a file it can write again.
A cut file must be refused.

Force recording (npz): an array replaced (another shape, dtype or values), a field deleted, or the
archive cut or overwritten. Loading must raise a ``CalibrationError`` or give a recording whose
arrays have the documented shapes and kinds; a cut archive must be refused.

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

from calibration.errors import CalibrationError
from calibration.force import ForceRecording, fit_force_calibration
from calibration.model import SkinCalibration
from calibration.report import summary_lines
from calibration.rig import indentation_plan
from drivers.skin.optics import OptoelectronicModel

from .conftest import optics_recording

EXAMPLES = int(os.environ.get("VTAC_FUZZ_EXAMPLES", "100"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


def mutate_tree(data: Any, path: list[int], action: str, value: Any) -> Any:
    """A copy of ``data`` with the node reached by ``path`` (indices into keys/items) replaced, deleted or shortened."""
    if not path or not isinstance(data, dict | list) or not data:
        if action == "shorten" and isinstance(data, list) and data:
            return data[:-1]
        return value
    keys = list(data) if isinstance(data, dict) else list(range(len(data)))
    key = keys[path[0] % len(keys)]
    copy: Any = dict(data) if isinstance(data, dict) else list(data)
    if len(path) == 1 and action == "delete":
        del copy[key]
        return copy
    copy[key] = mutate_tree(data[key], path[1:], action, value)
    return copy


@functools.cache
def calibration_text() -> str:
    """A fitted calibration's file (a module function, not a fixture: hypothesis would print it with every failure)."""
    plan = indentation_plan(trials_per_module=3, steps_per_trial=6, seed=3)
    fitted = fit_force_calibration(optics_recording(plan, OptoelectronicModel.from_seed(7, serial_number="SK-FUZZ")))
    with tempfile.TemporaryDirectory() as tmp:
        return fitted.calibration.save(Path(tmp) / "cal.json").read_text()


def check_usable(calibration: SkinCalibration, directory: Path) -> None:
    """What the consumers do with a calibration: none of it may fail or give non-finite numbers."""
    if calibration.has_force:
        counts = np.full((2, calibration.n_modules, 4), 2800.0)
        assert np.isfinite(calibration.counts_to_force(counts)).all()
    assert np.isfinite(calibration.module_positions_skin()).all()
    assert summary_lines(calibration)
    again = SkinCalibration.load(calibration.save(directory / "again.json"))
    np.testing.assert_array_equal(again.module_positions_ee, calibration.module_positions_ee)


@FUZZ
@given(
    path=st.lists(st.integers(0, 2**16), min_size=1, max_size=6),
    action=st.sampled_from(["replace", "delete", "shorten"]),
    value=json_values,
)
def test_calibration_tree_damage(path: list[int], action: str, value: Any) -> None:
    data = mutate_tree(json.loads(calibration_text()), path, action, value)
    with tempfile.TemporaryDirectory() as tmp:
        file = Path(tmp) / "cal.json"
        file.write_text(json.dumps(data))  # NaN and Infinity written as the non-JSON tokens Python accepts
        try:
            calibration = SkinCalibration.load(file)
        except CalibrationError as exc:
            assert str(file) in str(exc)
            event(f"{action}: refused")
            return
        event(f"{action}: loaded")
        check_usable(calibration, Path(tmp))


@FUZZ
@given(kind=st.sampled_from(["cut", "overwrite"]), where=st.floats(0.0, 1.0, exclude_max=True),
       noise=st.binary(min_size=1, max_size=16))
def test_calibration_text_damage(kind: str, where: float, noise: bytes) -> None:
    data = calibration_text().encode()
    at = int(where * len(data))
    damaged = data[:at] if kind == "cut" else data[:at] + noise + data[at + len(noise):]
    with tempfile.TemporaryDirectory() as tmp:
        file = Path(tmp) / "cal.json"
        file.write_bytes(damaged)
        try:
            calibration = SkinCalibration.load(file)
        except CalibrationError:
            event(f"{kind}: refused")
            return
        event(f"{kind}: loaded")
        assert not (kind == "cut" and data[at:].strip()), "a cut calibration file was loaded"
        check_usable(calibration, Path(tmp))


@functools.cache
def _recording_arrays() -> dict[str, np.ndarray]:
    plan = indentation_plan(modules=[0, 1], trials_per_module=2, steps_per_trial=3, n_unloaded=10)
    recording = optics_recording(plan, OptoelectronicModel.from_seed(3, serial_number="SK-FUZZ"))
    with tempfile.TemporaryDirectory() as tmp:
        with np.load(recording.save(Path(tmp) / "rec.npz")) as archive:
            return dict(archive)


arrays = st.one_of(
    st.builds(lambda shape, kind: np.zeros(shape, dtype=kind), st.lists(st.integers(0, 40), max_size=3).map(tuple),
              st.sampled_from([np.float64, np.int16, np.uint16, np.bool_, np.complex64, "<U4"])),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5).map(np.array),
    st.text(max_size=20).map(np.array),
    st.integers(-5, 5).map(np.array),
)


@FUZZ
@given(field=st.sampled_from(["format", "version", "serial_number", "counts", "reference_forces", "loaded_module", "trial",
                              "time_s", "reference_wrench", "procedure"]),
       action=st.sampled_from(["replace", "delete", "scale"]), value=arrays, factor=st.sampled_from([np.nan, -1.0, 1e300, 41]))
def test_recording_field_damage(field: str, action: str, value: np.ndarray, factor: float) -> None:
    fields = dict(_recording_arrays())
    if action == "delete":
        del fields[field]
    elif action == "replace":
        fields[field] = value
    elif np.issubdtype(fields[field].dtype, np.number):
        fields[field] = (fields[field] * factor).astype(fields[field].dtype) if factor == 41 else fields[field] * factor
    with tempfile.TemporaryDirectory() as tmp:
        file = Path(tmp) / "rec.npz"
        np.savez(file, **fields)
        try:
            recording = ForceRecording.load(file)
        except CalibrationError as exc:
            assert str(file) in str(exc)
            event(f"{action} {field}: refused")
            return
        event(f"{action} {field}: loaded")
        assert recording.counts.shape[1:] == (36, 4) and np.issubdtype(recording.counts.dtype, np.integer)
        assert np.isfinite(recording.reference_forces).all() and np.isfinite(recording.time_s).all()
        assert ((recording.loaded_module >= -1) & (recording.loaded_module < 36)).all()


@FUZZ
@given(kind=st.sampled_from(["cut", "overwrite"]), where=st.floats(0.0, 1.0, exclude_max=True),
       noise=st.binary(min_size=1, max_size=16))
def test_recording_byte_damage(kind: str, where: float, noise: bytes) -> None:
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **_recording_arrays())
    data = buffer.getvalue()
    at = int(where * len(data))
    damaged = data[:at] if kind == "cut" else data[:at] + noise + data[at + len(noise):]
    with tempfile.TemporaryDirectory() as tmp:
        file = Path(tmp) / "rec.npz"
        file.write_bytes(damaged)
        try:
            ForceRecording.load(file)
        except CalibrationError:
            event(f"{kind}: refused")
            return
        event(f"{kind}: loaded")
        assert kind != "cut", "a cut recording was loaded"
