from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from calibration.errors import CalibrationFormatError, NotCalibratedError, SerialMismatchError, UnsupportedVersionError
from calibration.force_model import model_exponents, monomial_exponents, polynomial_features
from calibration.model import FORMAT_VERSION, GridSpec, SkinCalibration, calibration_path, nominal_calibration
from drivers.skin.base import DEFAULT_T_EE_SKIN, ForceCalibration, nominal_module_positions


def test_nominal_geometry_matches_the_skin_frame_contract() -> None:
    cal = nominal_calibration("SK-1")
    expected = nominal_module_positions() @ DEFAULT_T_EE_SKIN[:3, :3].T + DEFAULT_T_EE_SKIN[:3, 3]
    np.testing.assert_allclose(cal.module_positions_ee, expected)
    np.testing.assert_allclose(cal.module_normals_ee, np.tile([0.0, 0.0, 1.0], (36, 1)))
    np.testing.assert_allclose(cal.module_positions_skin(), nominal_module_positions(), atol=1e-15)
    assert cal.records["geometry"].procedure == "nominal"
    with pytest.raises(NotCalibratedError):
        cal.counts_to_force(np.zeros((36, 4)))


def test_exponent_families() -> None:
    assert monomial_exponents(1).shape == (5, 4)
    assert monomial_exponents(2).shape == (15, 4)
    assert monomial_exponents(3).shape == (35, 4)
    additive = model_exponents("additive", 3)
    assert additive.shape == (13, 4) and np.all((additive > 0).sum(axis=1) <= 1)
    z = np.array([[2.0, -1.0, 0.5, 3.0]])
    phi = polynomial_features(z, monomial_exponents(2))
    np.testing.assert_allclose(phi[0], np.prod(z[0] ** monomial_exponents(2), axis=1))


def test_round_trip_preserves_forces_and_geometry(tmp_path: Path, fitted: SkinCalibration) -> None:
    path = fitted.save(tmp_path / "cal.json")
    loaded = SkinCalibration.load(path, expected_serial=fitted.serial_number)
    counts = np.random.default_rng(0).integers(1500, 3200, (20, 36, 4))
    np.testing.assert_allclose(loaded.counts_to_force(counts), fitted.counts_to_force(counts), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(loaded.module_positions_ee, fitted.module_positions_ee)
    assert [m.label for m in loaded.force_models or ()] == [m.label for m in fitted.force_models or ()]
    assert loaded.records["force"].details["usable_modules"] == 36
    data = json.loads(path.read_text())
    assert data["version"] == FORMAT_VERSION and data["serial_number"] == fitted.serial_number
    as_driver_sees_it: ForceCalibration = loaded  # the drivers' protocol, as plain data (checked by mypy)
    assert as_driver_sees_it.serial_number == fitted.serial_number
    assert [p.name for p in tmp_path.iterdir()] == ["cal.json"]  # atomic write leaves no temporary file


def test_file_for_another_skin_is_refused(tmp_path: Path) -> None:
    path = nominal_calibration("SK-A").save(tmp_path / "a.json")
    with pytest.raises(SerialMismatchError, match="SK-A"):
        SkinCalibration.load(path, expected_serial="SK-B")


@pytest.mark.parametrize("version", [0, 2, "1", None])
def test_unknown_version_is_refused(tmp_path: Path, version: object) -> None:
    data = nominal_calibration("SK-A").to_dict()
    data["version"] = version
    path = tmp_path / "v.json"
    path.write_text(json.dumps(data))
    with pytest.raises(UnsupportedVersionError):
        SkinCalibration.load(path)


def test_malformed_files_are_typed_errors(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text("{not json")
    with pytest.raises(CalibrationFormatError):
        SkinCalibration.load(path)
    path.write_text(json.dumps({"format": "something-else", "version": 1}))
    with pytest.raises(CalibrationFormatError, match="not a vtac skin calibration"):
        SkinCalibration.load(path)
    data = nominal_calibration("SK-A").to_dict()
    data["module_positions_ee"] = data["module_positions_ee"][:35]
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationFormatError, match="module_positions_ee"):
        SkinCalibration.load(path)


def test_dead_module_reports_zero_and_is_not_usable(fitted: SkinCalibration) -> None:
    models = list(fitted.force_models or ())
    from calibration.force_model import ModuleForceModel

    models[4] = ModuleForceModel.uncalibrated(dead=True)
    cal = fitted.with_force(models, fitted.tare_counts, fitted.records["force"])  # type: ignore[arg-type]
    counts = np.full((36, 4), 2000)
    forces = cal.counts_to_force(counts)
    assert np.all(forces[4] == 0.0) and np.all(np.abs(forces[5]) > 0)
    assert not cal.usable_modules[4] and cal.usable_modules.sum() == 35


def test_calibration_path_is_keyed_by_serial(tmp_path: Path) -> None:
    assert calibration_path("SK-5C000001", tmp_path) == tmp_path / "SK-5C000001.json"
    assert calibration_path("a/b", tmp_path).parent == tmp_path


def test_grid_spec_positions() -> None:
    grid = GridSpec(rows=2, cols=3, pitch_m=0.01, origin_m=(0.0, 0.0, 0.001))
    np.testing.assert_allclose(grid.module_positions()[0], [-0.01, -0.005, 0.001])
    np.testing.assert_allclose(grid.module_positions()[5], [0.01, 0.005, 0.001])


def _rewritten(tmp_path: Path, change) -> Path:  # type: ignore[no-untyped-def]
    data = nominal_calibration("SK-5C000000").to_dict()
    change(data)
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (lambda d: d["grid"].update(pitch_m=float("nan")), "NaN is not a JSON number"),
        (lambda d: d["grid"].update(pitch_m=0.0), "pitch_m must be a finite length"),
        (lambda d: d["grid"].update(pitch_m=-0.008), "pitch_m must be a finite length"),
        (lambda d: d["grid"].update(origin_m=[0, 0]), "origin_m must be 3 finite"),
        (lambda d: d["grid"].update(rows=2, cols=3), "grid is 2 x 3 modules"),
        (lambda d: d["grid"].update(rows=float("inf")), "malformed"),
        (lambda d: d.update(version="1"), "version '1' (a str, not an integer)"),
        (lambda d: d.update(version=True), "version True is not supported"),
        (lambda d: d.update(records=[1, 2]), "malformed"),
        (lambda d: d.update(T_ee_skin=[[float("inf")] * 4] * 4), "Infinity is not a JSON number"),
        (lambda d: d["module_positions_ee"].__setitem__(5, [1e308, 0.0, 0.0]), "1e+308 m from the flange"),
        (lambda d: d["module_normals_ee"].__setitem__(5, [0.0, 0.0, 2.0]), "not unit vectors"),
        (lambda d: d.update(tare_counts=[[-1.0] * 4] * 36), "tare_counts outside"),
    ],
)
def test_malformed_calibration_files_are_format_errors(tmp_path: Path, change, fragment: str) -> None:  # type: ignore[no-untyped-def]
    path = _rewritten(tmp_path, change)
    with pytest.raises(CalibrationFormatError, match=re.escape(fragment)) as info:
        SkinCalibration.load(path)
    assert str(path) in str(info.value)


def test_a_calibration_without_usable_module_is_refused_for_use() -> None:
    from calibration.force_model import ModuleForceModel
    from calibration.model import ProcedureRecord

    base = nominal_calibration("SK-5C000000")
    base.require_usable_forces()  # no force models: the device's own forces are used
    dead = base.with_force([ModuleForceModel.uncalibrated()] * 36, np.zeros((36, 4)), ProcedureRecord("", "force-fit"))
    with pytest.raises(NotCalibratedError, match="cal.json: none of the 36 modules"):
        dead.require_usable_forces("cal.json")


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_numbers_json_does_not_have_are_refused(tmp_path: Path, token: str) -> None:
    path = tmp_path / "cal.json"
    text = json.dumps(nominal_calibration("SK-5C000000").to_dict())
    path.write_text(text.replace('"pitch_m": 0.008333333333333333', f'"pitch_m": {token}'))
    assert token in path.read_text()
    with pytest.raises(CalibrationFormatError, match=re.escape(token)):
        SkinCalibration.load(path)


@pytest.mark.parametrize("matrix", [np.zeros((4, 4)), np.diag([2.0, 1.0, 1.0, 1.0]), np.diag([1.0, 1.0, -1.0, 1.0])],
                         ids=["singular", "scaling", "mirror"])
def test_a_mounting_that_is_not_rigid_is_refused(tmp_path: Path, matrix: np.ndarray) -> None:
    path = _rewritten(tmp_path, lambda d: d.update(T_ee_skin=matrix.tolist()))
    with pytest.raises(CalibrationFormatError, match="not a rigid transform"):
        SkinCalibration.load(path)


def test_force_statistics_of_the_wrong_length_are_refused(tmp_path: Path, fitted: SkinCalibration) -> None:
    data = fitted.to_dict()
    data["force_models"][3]["stats"]["r2"] = []
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationFormatError, match="stats r2 must hold one value per axis"):
        SkinCalibration.load(path)


@pytest.mark.parametrize(("exponent", "model"), [(10360, 0), (1, 0), (3, 35)])
def test_force_model_exponents_must_be_their_familys(tmp_path: Path, fitted: SkinCalibration, exponent: int,
                                                    model: int) -> None:
    data = fitted.to_dict()
    data["force_models"][model]["exponents"][1][0] += exponent  # 10,360 overflowed every force of the frame to NaN
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationFormatError, match="exponents are not those of"):
        SkinCalibration.load(path)
