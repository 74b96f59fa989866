"""Tare: each module's zero (raw counts with nothing touching the skin).

A tare is taken from N consecutive frames while the skin is known to be off contact. It is rejected, with a
message saying why, when the frames show load:

- the arm measures an external force above ``max_wrench_force_n`` (something touches the skin or the arm);
- the counts move during the window more than sensor noise allows (contact being made or broken, vibration);
- with a force calibration at hand, the new zero differs from the current one by the equivalent of more than
  ``max_force_n`` on any module (a steady load, e.g. the skin resting on an object), or the counts drifted
  by more than ``max_drift_counts`` (an unplausible jump for an unloaded skin).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.errors import InsufficientDataError, SerialMismatchError, TareRejectedError
from calibration.model import ProcedureRecord, SkinCalibration, utc_now
from drivers.arm.base import Arm
from drivers.skin.base import N_CHANNELS, N_MODULES, Skin


@dataclass(frozen=True)
class TareConfig:
    """Acceptance thresholds of a tare (counts, newtons)."""

    n_frames: int = 50
    min_frames: int = 10
    max_wrench_force_n: float = 0.5  # norm of the arm's measured external force
    max_count_std: float = 8.0  # per channel, within the window (sensor noise is a few counts)
    max_force_n: float = 0.3  # force equivalent of the change of zero, per module (needs force models)
    max_drift_counts: float = 400.0  # per channel, against the current zero
    timeout_s: float = 5.0


@dataclass(frozen=True, eq=False)
class TareResult:
    """A measured zero: mean and spread of the counts per module and channel."""

    counts: np.ndarray  # (36, 4) mean counts
    std: np.ndarray  # (36, 4) standard deviation over the window
    n_frames: int
    max_wrench_force_n: float | None  # largest arm force norm seen during the window, N
    shift_force_n: np.ndarray | None  # (36,) force equivalent of the change of zero, N (with force models)

    def record(self) -> ProcedureRecord:
        details: dict[str, object] = {
            "frames": self.n_frames,
            "max_count_std": float(self.std.max()),
            "max_wrench_force_n": self.max_wrench_force_n,
        }
        if self.shift_force_n is not None:
            details["max_shift_force_n"] = float(self.shift_force_n.max())
        return ProcedureRecord(utc_now(), "tare", details)


def estimate_tare(
    counts: np.ndarray,
    wrenches: np.ndarray | None = None,
    calibration: SkinCalibration | None = None,
    config: TareConfig | None = None,
) -> TareResult:
    """Zero counts from frames taken off contact.

    Parameters
    ----------
    counts : ndarray (N, 36, 4)
        Raw counts of N consecutive frames.
    wrenches : ndarray (M, 6), optional
        Arm wrenches measured during the window (N, N m); the force part is checked against the limit.
    calibration : SkinCalibration, optional
        Current calibration: with force models, the change of zero is converted to a force and checked.
    config : TareConfig, optional

    Raises
    ------
    TareRejectedError
        The frames show load; the message names the first violated criterion and the module.
    InsufficientDataError
        Fewer than ``config.min_frames`` frames.
    """
    config = config or TareConfig()
    counts = np.asarray(counts, dtype=float)
    if counts.ndim != 3 or counts.shape[1:] != (N_MODULES, N_CHANNELS):
        raise InsufficientDataError(f"tare needs counts of shape (N, {N_MODULES}, {N_CHANNELS}), got {counts.shape}")
    if counts.shape[0] < config.min_frames:
        raise InsufficientDataError(f"tare needs at least {config.min_frames} frames, got {counts.shape[0]}")

    max_wrench = None
    if wrenches is not None and np.size(wrenches):
        force_norms = np.linalg.norm(np.atleast_2d(np.asarray(wrenches, dtype=float))[:, :3], axis=1)
        max_wrench = float(force_norms.max())
        if max_wrench > config.max_wrench_force_n:
            raise TareRejectedError(
                f"tare rejected: the arm measures {max_wrench:.2f} N external force (limit {config.max_wrench_force_n:.2f} N); "
                "move the skin off contact"
            )

    mean = counts.mean(axis=0)
    std = counts.std(axis=0)
    module, channel = np.unravel_index(int(np.argmax(std)), std.shape)
    if std[module, channel] > config.max_count_std:
        raise TareRejectedError(
            f"tare rejected: module {module} channel {channel} varies by {std[module, channel]:.1f} counts rms during the window "
            f"(limit {config.max_count_std:.1f}); the skin is being loaded or unloaded"
        )

    shift_force = None
    if calibration is not None and calibration.tare_counts is not None:
        drift = np.abs(mean - calibration.tare_counts)
        drift[~calibration.usable_modules] = 0.0  # a dead module's zero says nothing about load
        module, channel = np.unravel_index(int(np.argmax(drift)), drift.shape)
        if drift[module, channel] > config.max_drift_counts:
            raise TareRejectedError(
                f"tare rejected: module {module} channel {channel} is {drift[module, channel]:.0f} counts from its zero "
                f"(limit {config.max_drift_counts:.0f}); the skin shows load"
            )
        if calibration.has_force:
            shift_force = np.linalg.norm(calibration.counts_to_force(mean), axis=1)
            shift_force[~calibration.usable_modules] = 0.0
            worst = int(np.argmax(shift_force))
            if shift_force[worst] > config.max_force_n:
                raise TareRejectedError(
                    f"tare rejected: module {worst} reads {shift_force[worst]:.2f} N against its current zero "
                    f"(limit {config.max_force_n:.2f} N); the skin shows load"
                )
    return TareResult(
        counts=mean, std=std, n_frames=int(counts.shape[0]), max_wrench_force_n=max_wrench, shift_force_n=shift_force
    )


def tare_skin(
    skin: Skin,
    calibration: SkinCalibration,
    arm: Arm | None = None,
    config: TareConfig | None = None,
) -> tuple[SkinCalibration, TareResult]:
    """Take a tare on a connected skin (and arm, whose wrench is checked) and return the updated calibration.

    The arm is sampled before and after the frames, so a contact during the window is seen by the wrench
    check as well as by the count spread.
    """
    config = config or TareConfig()
    if config.n_frames < config.min_frames:  # refused before reading the skin
        raise InsufficientDataError(f"tare needs at least {config.min_frames} frames, asked for {config.n_frames}")
    identity = skin.identify()
    if identity.serial_number != calibration.serial_number:
        raise SerialMismatchError(
            f"calibration is for skin {calibration.serial_number!r}, the connected skin is {identity.serial_number!r}"
        )
    wrenches = [arm.state().wrench] if arm is not None else []
    frames = skin.wait_frames(config.n_frames, timeout=config.timeout_s)
    if arm is not None:
        wrenches.append(arm.state().wrench)
    counts = np.stack([f.counts for f in frames])
    result = estimate_tare(counts, np.array(wrenches) if wrenches else None, calibration, config)
    return calibration.with_tare(result.counts, result.record()), result
