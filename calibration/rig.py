"""The force-calibration procedure: an indenter loads one module at a time while a reference sensor measures.

A calibration bench holds the skin under a three-axis indenter (a stage with a rounded tip) in series with a
reference force/torque sensor. The procedure (:func:`indentation_plan`) tares with the skin unloaded, then
visits every module and runs several load trials on it, each a smooth rise and fall of a load with a normal
part (pressing, ``Fz < 0`` in the skin frame) and a shear part no larger than friction allows. At every step
the skin's raw counts are read through its driver and the sensor's wrench is recorded: the result is a
:class:`~calibration.force.ForceRecording`.

:class:`SimulatedIndenterRig` is the simulated bench: it is the force source of the simulated skin (the
load it applies is what the skin's optics see) and it simulates the reference sensor with Gaussian noise.
What it does not model: indenter compliance and positioning error (the load lands exactly on the module
and nowhere else), sensor drift, temperature, and load spreading to neighbouring modules.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from calibration.errors import CalibrationError
from calibration.force import UNLOADED, ForceRecording
from calibration.sampling import FrameClock, frames_after
from drivers.skin.base import N_MODULES, Skin, nominal_module_positions

# The skin's datasheet full scale per module (drivers/skin/optics.py): 10 N normal, 3 N shear per axis.
DEFAULT_MAX_NORMAL_N = 9.5
DEFAULT_MAX_SHEAR_N = 2.8
DEFAULT_FRICTION = 0.8


@dataclass(frozen=True, eq=False)
class IndentationPlan:
    """Per-step loads of a force-calibration run."""

    loads: np.ndarray  # (T, 36, 3) N, skin frame, nonzero on the loaded module only
    loaded_module: np.ndarray  # (T,) int, -1 unloaded
    trial: np.ndarray  # (T,) int, -1 unloaded

    @property
    def n_steps(self) -> int:
        return int(self.loads.shape[0])


def indentation_plan(
    modules: list[int] | range | None = None,
    trials_per_module: int = 6,
    steps_per_trial: int = 12,
    n_unloaded: int = 40,
    max_normal_n: float = DEFAULT_MAX_NORMAL_N,
    max_shear_n: float = DEFAULT_MAX_SHEAR_N,
    friction: float = DEFAULT_FRICTION,
    seed: int = 0,
) -> IndentationPlan:
    """Load steps for a calibration run: unloaded frames first, then trials module by module.

    Per module, the trials' peak normal loads are stratified over ``[0.15, 1] * max_normal_n`` (one per
    equal-width bin, in random order), their shear directions spread around the circle (one per sector),
    the shear magnitude uniform in 30-100 % of ``min(max_shear_n, friction * normal)``: every module's
    trials cover the calibrated range, so the fit interpolates rather than extrapolates. The load follows
    ``sin^2`` from zero to the peak and back, and unloaded steps between modules let the fit see the zero
    again.
    """
    if trials_per_module < 2 or steps_per_trial < 3:
        raise CalibrationError("the plan needs at least 2 trials per module (held-out split) and 3 steps per trial")
    rng = np.random.default_rng(seed)
    modules = list(range(N_MODULES)) if modules is None else list(modules)
    loads: list[np.ndarray] = [np.zeros((n_unloaded, N_MODULES, 3))]
    loaded: list[np.ndarray] = [np.full(n_unloaded, UNLOADED)]
    trials: list[np.ndarray] = [np.full(n_unloaded, UNLOADED)]
    shape = np.sin(np.pi * np.arange(1, steps_per_trial + 1) / (steps_per_trial + 1)) ** 2
    trial = 0
    for module in modules:
        # Stratified per module, so that every module's trials span the whole range: peak normal loads in
        # equal-probability bins, shear directions spread around the circle, shear mostly near the limit.
        n = trials_per_module
        normals = (0.15 + 0.85 * (rng.permutation(n) + rng.uniform(0.0, 1.0, n)) / n) * max_normal_n
        angles = 2.0 * math.pi * (np.arange(n) + rng.uniform(0.0, 1.0, n)) / n
        fractions = rng.uniform(0.3, 1.0, n)
        for normal, angle, fraction in zip(normals, angles, fractions, strict=True):
            shear = fraction * min(max_shear_n, friction * normal)
            peak = np.array([shear * math.cos(angle), shear * math.sin(angle), -normal])
            block = np.zeros((steps_per_trial, N_MODULES, 3))
            block[:, module] = shape[:, None] * peak
            loads.append(block)
            loaded.append(np.full(steps_per_trial, module))
            trials.append(np.full(steps_per_trial, trial))
            trial += 1
        loads.append(np.zeros((2, N_MODULES, 3)))
        loaded.append(np.full(2, UNLOADED))
        trials.append(np.full(2, UNLOADED))
    return IndentationPlan(np.concatenate(loads), np.concatenate(loaded).astype(int), np.concatenate(trials).astype(int))


class IndenterRig(Protocol):
    """A bench that applies a load to the skin and measures it with a reference sensor."""

    def apply(self, loads: np.ndarray) -> None:
        """Apply per-module loads ``(36, 3)`` N (skin frame) and hold them until the next call."""
        ...

    def reference_wrench(self) -> np.ndarray:
        """The reference sensor's wrench ``(6,)`` N, N m in the skin frame, about the skin origin."""
        ...


class SimulatedIndenterRig:
    """The simulated bench; pass it as the simulated skin's ``force_source``.

    Parameters
    ----------
    force_noise_n, torque_noise_nm
        Standard deviation of the reference sensor's white noise (an ATI Nano17 class sensor: a few mN).
    seed
        Seed of the sensor noise.
    """

    def __init__(self, force_noise_n: float = 0.005, torque_noise_nm: float = 5e-5, seed: int = 0) -> None:
        self.force_noise_n = force_noise_n
        self.torque_noise_nm = torque_noise_nm
        self._rng = np.random.default_rng(seed)
        self._loads = np.zeros((N_MODULES, 3))
        self._lock = threading.Lock()
        self._lever = nominal_module_positions()

    def __call__(self) -> np.ndarray:
        """Force source of the simulated skin: the load currently applied, ``(36, 3)`` N."""
        with self._lock:
            return self._loads.copy()

    def apply(self, loads: np.ndarray) -> None:
        loads = np.asarray(loads, dtype=np.float64)
        if loads.shape != (N_MODULES, 3):
            raise CalibrationError(f"indenter loads must be ({N_MODULES}, 3), got {loads.shape}")
        with self._lock:
            self._loads = loads.copy()

    def reference_wrench(self) -> np.ndarray:
        with self._lock:
            loads = self._loads.copy()
        force = loads.sum(axis=0)
        torque = np.cross(self._lever, loads).sum(axis=0)
        noise = np.concatenate([self._rng.normal(0, self.force_noise_n, 3), self._rng.normal(0, self.torque_noise_nm, 3)])
        return np.concatenate([force, torque]) + noise


def record_force_calibration(
    skin: Skin,
    rig: IndenterRig,
    plan: IndentationPlan,
    frames_per_step: int = 1,
    timeout_s: float = 2.0,
    warmup_frames: int = 100,
    margin_s: float = 0.002,
    procedure_name: str = "indenter",
) -> ForceRecording:
    """Run a plan on a connected skin and rig; returns the synchronised recording.

    After each load change only frames sampled after the change are kept (sample times from the device
    clock, :class:`FrameClock`); ``frames_per_step`` of them are recorded, each with a fresh reference
    reading. The reference force is attributed to the module the plan loads (the indenter touches only
    that module).
    """
    identity = skin.identify()
    clock = FrameClock()
    for frame in skin.wait_frames(warmup_frames, timeout=timeout_s + warmup_frames * 0.05):
        clock.observe(frame.device_time_us, frame.host_time_ns)
    counts: list[np.ndarray] = []
    forces: list[np.ndarray] = []
    wrenches: list[np.ndarray] = []
    modules: list[int] = []
    trials: list[int] = []
    times: list[float] = []
    t0 = time.monotonic_ns()
    for step in range(plan.n_steps):
        rig.apply(plan.loads[step])
        applied_ns = time.monotonic_ns()
        module = int(plan.loaded_module[step])
        for frame in frames_after(skin, clock, applied_ns, frames_per_step, timeout_s, margin_s):
            wrench = rig.reference_wrench()
            reference = np.zeros((N_MODULES, 3))
            if module >= 0:
                reference[module] = wrench[:3]
            counts.append(np.asarray(frame.counts, dtype=np.uint16))
            forces.append(reference)
            wrenches.append(wrench)
            modules.append(module)
            trials.append(int(plan.trial[step]))
            times.append((frame.host_time_ns - t0) * 1e-9)
    rig.apply(np.zeros((N_MODULES, 3)))
    return ForceRecording(
        serial_number=identity.serial_number,
        counts=np.stack(counts),
        reference_forces=np.stack(forces),
        loaded_module=np.asarray(modules, dtype=int),
        trial=np.asarray(trials, dtype=int),
        time_s=np.asarray(times),
        reference_wrench=np.stack(wrenches),
        procedure={
            "name": procedure_name,
            "steps": plan.n_steps,
            "frames_per_step": frames_per_step,
            "trials": int(plan.trial.max()) + 1,
            "max_normal_n": float(-plan.loads[..., 2].min()),
            "max_shear_n": float(np.linalg.norm(plan.loads[..., :2], axis=-1).max()),
        },
    )
