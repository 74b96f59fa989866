from __future__ import annotations

import numpy as np
import pytest

from calibration.errors import InsufficientDataError, SerialMismatchError, TareRejectedError
from calibration.model import SkinCalibration, nominal_calibration
from calibration.tare import estimate_tare, tare_skin
from drivers.skin.optics import OptoelectronicModel
from vtac.app.benches import simulated_skin


def _frames(model: OptoelectronicModel, loads: np.ndarray, n: int = 40, noise: float = 2.0) -> np.ndarray:
    rng = np.random.default_rng(0)
    return model.force_to_counts(loads, quantize=False)[None] + rng.normal(0.0, noise, (n, 36, 4))


def test_unloaded_frames_give_the_rest_counts(optics_model: OptoelectronicModel, fitted: SkinCalibration) -> None:
    counts = _frames(optics_model, np.zeros((36, 3)))
    result = estimate_tare(counts, np.zeros((5, 6)), fitted)
    np.testing.assert_allclose(result.counts, optics_model.rest_counts(), atol=1.5)
    assert result.shift_force_n is not None and result.shift_force_n.max() < 0.1
    updated = fitted.with_tare(result.counts, result.record())
    assert updated.records["tare"].procedure == "tare"


def test_arm_wrench_above_threshold_rejects(optics_model: OptoelectronicModel) -> None:
    counts = _frames(optics_model, np.zeros((36, 3)))
    wrench = np.zeros((3, 6))
    wrench[1, 2] = -1.2
    with pytest.raises(TareRejectedError, match="1.20 N"):
        estimate_tare(counts, wrench)


def test_changing_counts_reject(optics_model: OptoelectronicModel) -> None:
    counts = _frames(optics_model, np.zeros((36, 3)))
    loads = np.zeros((36, 3))
    loads[9, 2] = -2.0
    counts[20:] = _frames(optics_model, loads, n=20)
    with pytest.raises(TareRejectedError, match="module 9"):
        estimate_tare(counts)


def test_steady_load_rejects_against_the_force_models(optics_model: OptoelectronicModel, fitted: SkinCalibration) -> None:
    loads = np.zeros((36, 3))
    loads[14, 2] = -0.8  # a light object resting on the skin: steady counts, no arm wrench to speak of
    counts = _frames(optics_model, loads)
    estimate_tare(counts)  # without a force calibration a steady load cannot be told from a zero
    with pytest.raises(TareRejectedError, match=r"module 14 reads 0\.[78]\d N"):
        estimate_tare(counts, np.zeros((2, 6)), fitted)


def test_too_few_frames() -> None:
    with pytest.raises(InsufficientDataError):
        estimate_tare(np.zeros((3, 36, 4)))


def test_tare_through_the_simulated_skin_driver() -> None:
    load = np.zeros((36, 3))
    with simulated_skin(seed=4, force_source=lambda: load) as skin:
        serial = skin.identify().serial_number
        calibration, result = tare_skin(skin, nominal_calibration(serial))
        truth = OptoelectronicModel.from_seed(4).rest_counts()
        np.testing.assert_allclose(calibration.tare_counts, truth, atol=2.0)  # type: ignore[arg-type]
        assert result.n_frames == 50
        with pytest.raises(SerialMismatchError):
            tare_skin(skin, nominal_calibration("SK-OTHER"))
