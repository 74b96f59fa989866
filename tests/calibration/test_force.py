from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calibration.errors import CalibrationFormatError, SerialMismatchError, UnsupportedVersionError
from calibration.force import ForceFitConfig, ForceRecording, fit_force_calibration
from calibration.model import SkinCalibration, nominal_calibration
from calibration.rig import indentation_plan
from drivers.skin.optics import FULL_SCALE_NORMAL_N, OptoelectronicModel

from .conftest import SERIAL, optics_recording


def _truth_rmse(calibration: SkinCalibration, model: OptoelectronicModel, seed: int = 11) -> np.ndarray:
    """Per-axis RMSE (N) on fresh loads the fit never saw, against the optics' exact counts."""
    plan = indentation_plan(trials_per_module=3, steps_per_trial=10, seed=seed)
    counts = model.force_to_counts(plan.loads)
    error = calibration.counts_to_force(counts) - plan.loads
    usable = calibration.usable_modules
    return np.sqrt(np.mean(error[:, usable] ** 2, axis=(0, 1)))


def test_fit_meets_five_percent_of_full_scale(fitted: SkinCalibration, optics_model: OptoelectronicModel) -> None:
    rmse = _truth_rmse(fitted, optics_model)
    assert np.all(rmse < 0.05 * FULL_SCALE_NORMAL_N)
    assert np.all(rmse < 0.01 * FULL_SCALE_NORMAL_N)  # measured about 0.2 % of full scale
    for model in fitted.force_models or ():
        assert model.stats is not None
        assert min(model.stats.r2) > 0.98
        assert max(model.stats.heldout_rmse_n) < 0.05 * FULL_SCALE_NORMAL_N


def test_nonlinear_models_win_on_the_nonlinear_optics(fitted: SkinCalibration, optics_model: OptoelectronicModel) -> None:
    kinds = [m.kind for m in fitted.force_models or ()]
    assert kinds.count("affine") < len(kinds) / 2
    plan = indentation_plan(trials_per_module=8, steps_per_trial=10, seed=3)
    affine_only = fit_force_calibration(optics_recording(plan, optics_model), config=ForceFitConfig(families=(("affine", 1),)))
    assert {m.kind for m in affine_only.models} == {"affine"}
    assert _truth_rmse(affine_only.calibration, optics_model).mean() > 2 * _truth_rmse(fitted, optics_model).mean()


def test_dead_and_saturated_modules_are_flagged(optics_model: OptoelectronicModel) -> None:
    plan = indentation_plan(trials_per_module=4, steps_per_trial=8, seed=5)
    result = fit_force_calibration(optics_recording(plan, optics_model, dead=(3,), stuck_high=(20,)))
    flags = {i: (m.dead, m.saturated, m.usable) for i, m in enumerate(result.models)}
    assert flags[3] == (True, False, False)
    assert flags[20] == (False, True, False)
    assert sum(m.usable for m in result.models) == 34
    forces = result.calibration.counts_to_force(optics_model.force_to_counts(plan.loads[60:70]))
    assert np.all(forces[:, [3, 20]] == 0.0)
    details = result.calibration.records["force"].details
    assert details["dead_modules"] == [3] and details["saturated_modules"] == [20]


def test_recording_round_trip_and_typed_errors(tmp_path: Path, optics_model: OptoelectronicModel) -> None:
    plan = indentation_plan(modules=[0, 1], trials_per_module=2, steps_per_trial=3, n_unloaded=10)
    recording = optics_recording(plan, optics_model)
    path = recording.save(tmp_path / "rec.npz")
    loaded = ForceRecording.load(path, expected_serial=SERIAL)
    np.testing.assert_array_equal(loaded.counts, recording.counts)
    np.testing.assert_array_equal(loaded.trial, recording.trial)
    assert loaded.procedure == {"name": "optics"}
    with pytest.raises(SerialMismatchError):
        ForceRecording.load(path, expected_serial="SK-OTHER")
    with pytest.raises(SerialMismatchError):
        fit_force_calibration(recording, nominal_calibration("SK-OTHER"))
    np.savez(tmp_path / "other.npz", format=np.array("vtac-force-recording"), version=np.array(9))
    with pytest.raises(UnsupportedVersionError):
        ForceRecording.load(tmp_path / "other.npz")
    (tmp_path / "junk.npz").write_bytes(b"not an npz")
    with pytest.raises(CalibrationFormatError):
        ForceRecording.load(tmp_path / "junk.npz")


def test_fit_keeps_geometry_of_the_base(optics_model: OptoelectronicModel) -> None:
    base = nominal_calibration(SERIAL)
    moved = base.with_geometry(base.T_ee_skin, base.module_positions_ee + 0.001, base.module_normals_ee, base.records["geometry"])
    plan = indentation_plan(trials_per_module=3, steps_per_trial=5, seed=2)
    result = fit_force_calibration(optics_recording(plan, optics_model), moved)
    np.testing.assert_array_equal(result.calibration.module_positions_ee, moved.module_positions_ee)
    np.testing.assert_allclose(result.calibration.tare_counts, optics_model.rest_counts(), atol=2.0)


def test_a_fit_without_any_usable_module_is_refused(optics_model: OptoelectronicModel) -> None:
    from calibration.errors import InsufficientDataError

    plan = indentation_plan(trials_per_module=2, steps_per_trial=3, seed=5)  # under ten loaded samples per module
    with pytest.raises(InsufficientDataError, match="no module could be calibrated"):
        fit_force_calibration(optics_recording(plan, optics_model))
    everything_dead = indentation_plan(trials_per_module=4, steps_per_trial=8, seed=5)
    with pytest.raises(InsufficientDataError, match="36 dead"):
        fit_force_calibration(optics_recording(everything_dead, optics_model, dead=tuple(range(36))))


def test_damaged_recordings_are_format_errors(tmp_path: Path, optics_model: OptoelectronicModel) -> None:
    plan = indentation_plan(modules=[0, 1], trials_per_module=2, steps_per_trial=3, n_unloaded=10)
    path = optics_recording(plan, optics_model).save(tmp_path / "rec.npz")
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with np.load(path) as archive:
        fields = dict(archive)
    np.savez(tmp_path / "float_counts.npz", **{**fields, "counts": fields["counts"].astype(float)})
    np.savez(tmp_path / "nan_forces.npz", **{**fields, "reference_forces": fields["reference_forces"] * np.nan})
    np.savez(tmp_path / "bad_module.npz", **{**fields, "loaded_module": fields["loaded_module"] + 40})
    np.savez(tmp_path / "no_time.npz", **{k: v for k, v in fields.items() if k != "time_s"})
    np.savez(tmp_path / "string_version.npz", **{**fields, "version": np.array("1")})
    np.savez(tmp_path / "bad_procedure.npz", **{**fields, "procedure": np.array("{not json")})
    np.save(tmp_path / "bare.npy", np.zeros(3))
    for name, fragment in [("cut.npz", "damaged"), ("float_counts.npz", "counts is float64"),
                           ("nan_forces.npz", "non-finite"), ("bad_module.npz", "loaded_module outside"),
                           ("no_time.npz", "lacks 'time_s'"), ("string_version.npz", "version '1'"),
                           ("bad_procedure.npz", "damaged"), ("bare.npy", "bare array")]:
        with pytest.raises(CalibrationFormatError, match=fragment):
            ForceRecording.load(tmp_path / name)
    with pytest.raises(FileNotFoundError):
        ForceRecording.load(tmp_path / "missing.npz")
