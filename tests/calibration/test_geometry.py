from __future__ import annotations

import numpy as np
import pytest

from calibration.geometry import (
    GeometryConfig,
    PlateReference,
    fit_mounting,
    fit_plane_normal,
    fit_plate_heights,
    levelling_rotation,
)
from calibration.model import SkinCalibration, nominal_calibration, transform_points
from drivers.arm.base import TOOL_DOWN, pose
from drivers.sim.imperfections import axis_rotation
from drivers.sim.pads import PadParams, normal_force
from drivers.skin.base import DEFAULT_T_EE_SKIN, nominal_module_positions
from vtac.app.benches import calibrate_geometry_on_simulated_bench, perturbed_skin


def test_mounting_fit_recovers_a_rigid_transform() -> None:
    T = DEFAULT_T_EE_SKIN.copy()
    T[:3, :3] = axis_rotation(np.array([0.3, -0.2, 1.0]), 0.02)
    T[:3, 3] += [0.001, -0.0005, 0.0008]
    points = transform_points(T, nominal_module_positions())
    np.testing.assert_allclose(fit_mounting(nominal_module_positions(), points), T, atol=1e-12)


def test_levelling_turns_the_skin_normal_to_base_down() -> None:
    normal = np.array([0.01, -0.004, 1.0])
    R = levelling_rotation(normal)
    np.testing.assert_allclose(R @ (normal / np.linalg.norm(normal)), [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(levelling_rotation(np.array([0.0, 0.0, 1.0])), TOOL_DOWN)
    points = transform_points(DEFAULT_T_EE_SKIN, nominal_module_positions())
    points[:, 2] += 0.01 * points[:, 0]  # a skin tilted about y
    assert fit_plane_normal(points, np.array([0.0, 0.0, 1.0]))[0] == pytest.approx(-0.01 / np.sqrt(1.0001), rel=1e-9)


def test_plate_fit_finds_each_module_height_from_hertz_contacts() -> None:
    """Forces follow the pads' Hertz law: the zero crossing of F^(2/3) is where each sensing surface meets the plate."""
    rng = np.random.default_rng(1)
    true = transform_points(DEFAULT_T_EE_SKIN, nominal_module_positions())
    true[:, 2] += rng.uniform(-3e-4, 3e-4, 36)
    plate = PlateReference(0.010, (0.45, 0.0))
    poses, forces = [], []
    for depth in np.arange(-1e-3, 4e-4, 2e-5):  # EE z so that the nominal surface is `depth` above... below the plate
        T = pose((0.45, 0.0, plate.height_m + 0.035 + depth))
        heights = transform_points(T, true)[:, 2] - plate.height_m
        f = np.zeros((36, 3))
        f[:, 2] = -normal_force(-heights, 0.0, PadParams())
        poses.append(T)
        forces.append(f)
    estimate = transform_points(DEFAULT_T_EE_SKIN, nominal_module_positions())
    z, fitted, residual = fit_plate_heights(np.stack(poses), np.stack(forces), plate, estimate, GeometryConfig())
    assert fitted.all()
    np.testing.assert_allclose(z, true[:, 2], atol=2e-6)
    assert np.nanmax(residual) < 1e-3


@pytest.mark.slow
def test_module_positions_within_0_3_mm_through_the_real_drivers(fitted_sim: SkinCalibration) -> None:
    """Simulated arm + perturbed skin (modules off by up to 2 mm, mounting off by 1 mm and 0.5 deg), forces read
    from the simulated skin through the serial driver and the fitted force models."""
    truth = perturbed_skin(seed=2)
    modules = [0, 5, 14, 21, 30, 35]  # corners and centre: the full 36 take minutes (docs/calibration.md)
    run = calibrate_geometry_on_simulated_bench(fitted_sim, truth, config=GeometryConfig(iterations=3), modules=modules)
    true_ee = truth.module_positions_ee()
    nominal_error = np.linalg.norm(fitted_sim.module_positions_ee - true_ee, axis=1)
    error = np.linalg.norm(run.result.module_positions_ee - true_ee, axis=1)  # type: ignore[attr-defined]
    assert nominal_error[modules].max() > 1e-3  # the skin really is miscalibrated
    assert np.sqrt(np.mean(error[modules] ** 2)) < 0.3e-3
    # Heights come from the plate for every module, balanced or not.
    z_error = run.result.module_positions_ee[:, 2] - true_ee[:, 2]  # type: ignore[attr-defined]
    assert np.abs(z_error).max() < 0.05e-3
    record = run.result.calibration.records["geometry"]  # type: ignore[attr-defined]
    assert record.procedure == "plate-and-sphere" and record.details["presses"] == run.result.presses  # type: ignore[attr-defined]


@pytest.fixture(scope="module")
def fitted_sim() -> SkinCalibration:
    """Force models of the simulated skin (seed 0) fitted from its optics, serial number as the device reports it."""
    from calibration.force import fit_force_calibration
    from calibration.rig import indentation_plan
    from drivers.skin.codec import format_serial_number
    from drivers.skin.optics import OptoelectronicModel

    from .conftest import optics_recording

    model = OptoelectronicModel.from_seed(0, serial_number=format_serial_number(0x5C000000))
    plan = indentation_plan(trials_per_module=8, steps_per_trial=10, seed=3)
    calibration = fit_force_calibration(optics_recording(plan, model)).calibration
    assert calibration.serial_number == nominal_calibration("SK-5C000000").serial_number
    return calibration
