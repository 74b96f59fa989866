"""Shared fixtures: recordings made from the simulated skin's optoelectronic model (known truth)."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.force import ForceRecording, fit_force_calibration
from calibration.model import SkinCalibration
from calibration.rig import IndentationPlan, indentation_plan
from drivers.skin.optics import OptoelectronicModel

SERIAL = "SK-TEST-0001"


def optics_recording(
    plan: IndentationPlan,
    model: OptoelectronicModel,
    noise_counts: float = 2.0,
    seed: int = 0,
    dead: tuple[int, ...] = (),
    stuck_high: tuple[int, ...] = (),
) -> ForceRecording:
    """Counts the optics produce for the plan's loads (the bench's ideal measurement), with ADC noise."""
    rng = np.random.default_rng(seed)
    counts = model.force_to_counts(plan.loads, quantize=False) + rng.normal(0.0, noise_counts, (plan.n_steps, 36, 4))
    counts = np.clip(np.rint(counts), 0, 4095).astype(np.uint16)
    counts[:, list(dead)] = 0
    counts[:, list(stuck_high)] = 4095
    reference = plan.loads + rng.normal(0.0, 0.005, plan.loads.shape) * (plan.loads != 0)
    wrench = np.zeros((plan.n_steps, 6))
    wrench[:, :3] = reference.sum(axis=1)
    return ForceRecording(
        serial_number=model.serial_number or SERIAL,
        counts=counts,
        reference_forces=reference,
        loaded_module=plan.loaded_module,
        trial=plan.trial,
        time_s=np.arange(plan.n_steps) * 0.005,
        reference_wrench=wrench,
        procedure={"name": "optics"},
    )


@pytest.fixture(scope="session")
def optics_model() -> OptoelectronicModel:
    return OptoelectronicModel.from_seed(7, serial_number=SERIAL)


@pytest.fixture(scope="session")
def fitted(optics_model: OptoelectronicModel) -> SkinCalibration:
    plan = indentation_plan(trials_per_module=8, steps_per_trial=10, seed=3)
    return fit_force_calibration(optics_recording(plan, optics_model)).calibration
