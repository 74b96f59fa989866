"""A module's force model: the polynomial family it belongs to, its coefficients, its fit statistics, and
its form in a calibration file. :class:`calibration.model.SkinCalibration` holds one per module."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from calibration.errors import (
    CalibrationFormatError,
)
from drivers.skin.base import (
    N_CHANNELS,
)

_MAX_MODEL_DEGREE = 6  # the fit's families go to degree 4 (calibration.force.ForceFitConfig)
FORCE_AXES = ("Fx", "Fy", "Fz")


@dataclass(frozen=True)
class FitStatistics:
    """How well one module's force model reproduces the reference sensor (newtons, per axis Fx, Fy, Fz).

    ``rmse_n`` and ``r2`` are over all the module's samples (the final model is refitted on all of them);
    ``heldout_rmse_n`` is the error on the held-out load trials of the model-selection split, the honest
    figure. ``full_scale_n`` is the largest absolute reference force per axis in the calibration data.
    """

    rmse_n: tuple[float, float, float]
    r2: tuple[float, float, float]
    heldout_rmse_n: tuple[float, float, float]
    full_scale_n: tuple[float, float, float]
    n_samples: int
    n_heldout: int
    candidates: dict[str, float] = field(default_factory=dict)  # model kind -> mean held-out RMSE (N)
    n_rejected: int = 0  # outlier samples dropped before the fit

    def rmse_fraction_of_full_scale(self) -> np.ndarray:
        """Held-out RMSE per axis as a fraction of the largest reference force magnitude of the module."""
        scale = max(float(np.max(self.full_scale_n)), 1e-12)
        return np.asarray(self.heldout_rmse_n) / scale


@dataclass(frozen=True, eq=False)
class ModuleForceModel:
    """One module's map from its four tared counts to a force in the skin frame.

    ``F = C @ phi(z)`` with ``z = (counts - tare - input_offset) / input_scale`` and ``phi(z)_k =
    prod_j z_j ** exponents[k, j]``: the affine model is ``exponents = [0, I4]`` (3 x 5 coefficients), a
    degree-d polynomial lists every monomial up to degree d. ``z`` is first clipped to ``[input_min,
    input_max]``, the range the fit saw: beyond it a polynomial extrapolates wildly, a clipped one saturates.
    Everything is plain numbers, so it is stored in JSON as is.
    """

    kind: str  # "affine" | "additive" | "polynomial" | "none" (not calibrated: outputs zero)
    exponents: np.ndarray  # (n_features, 4) int
    coefficients: np.ndarray  # (3, n_features) newtons
    input_offset: np.ndarray  # (4,) counts
    input_scale: np.ndarray  # (4,) counts
    dead: bool = False
    saturated: bool = False
    ridge_alpha: float = 0.0
    stats: FitStatistics | None = None
    input_min: np.ndarray | None = None  # (4,) scaled inputs z; None: no clipping
    input_max: np.ndarray | None = None

    @property
    def usable(self) -> bool:
        """Whether the module's forces can be trusted (a dead or saturated module reports zero force)."""
        return self.kind != "none" and not self.dead and not self.saturated

    @property
    def label(self) -> str:
        """Kind and degree, e.g. ``additive3``."""
        return self.kind if self.kind in ("affine", "none") else f"{self.kind}{self.degree}"

    @property
    def degree(self) -> int:
        return int(self.exponents.sum(axis=1).max()) if self.exponents.size else 0

    def predict(self, delta_counts: np.ndarray) -> np.ndarray:
        """Forces ``(..., 3)`` N from tared counts ``(..., 4)``."""
        z = (np.asarray(delta_counts, dtype=float) - self.input_offset) / self.input_scale
        if self.input_min is not None and self.input_max is not None:
            z = np.clip(z, self.input_min, self.input_max)
        return polynomial_features(z, self.exponents) @ self.coefficients.T

    @staticmethod
    def uncalibrated(dead: bool = False, saturated: bool = False, stats: FitStatistics | None = None) -> ModuleForceModel:
        return ModuleForceModel(
            kind="none",
            exponents=np.zeros((1, N_CHANNELS), dtype=int),
            coefficients=np.zeros((3, 1)),
            input_offset=np.zeros(N_CHANNELS),
            input_scale=np.ones(N_CHANNELS),
            dead=dead,
            saturated=saturated,
            stats=stats,
        )


def monomial_exponents(degree: int, n_inputs: int = N_CHANNELS) -> np.ndarray:
    """Every monomial of ``n_inputs`` variables up to ``degree``, ``(n_features, n_inputs)``, constant first, by degree."""
    rows: list[tuple[int, ...]] = []

    def extend(prefix: tuple[int, ...], remaining: int, position: int) -> None:
        if position == n_inputs - 1:
            rows.append((*prefix, remaining))
            return
        for power in range(remaining, -1, -1):
            extend((*prefix, power), remaining - power, position + 1)

    for total in range(degree + 1):
        extend((), total, 0)
    return np.array(rows, dtype=int)


MODEL_KINDS = ("affine", "additive", "polynomial", "none")


def model_exponents(kind: str, degree: int, n_inputs: int = N_CHANNELS) -> np.ndarray:
    """Monomials of a model family: ``affine`` (degree 1), ``additive`` (constant and pure powers of each
    input up to ``degree``, no cross terms) or ``polynomial`` (every monomial up to ``degree``)."""
    if kind == "affine":
        return monomial_exponents(1, n_inputs)
    if kind == "polynomial":
        return monomial_exponents(degree, n_inputs)
    if kind == "additive":
        rows = [np.zeros(n_inputs, dtype=int)]
        for power in range(1, degree + 1):
            for j in range(n_inputs):
                row = np.zeros(n_inputs, dtype=int)
                row[j] = power
                rows.append(row)
        return np.array(rows)
    raise ValueError(f"unknown model kind {kind!r}")


def polynomial_features(z: np.ndarray, exponents: np.ndarray) -> np.ndarray:
    """Monomials ``(..., n_features)`` of ``z`` ``(..., n_inputs)``; integer powers, so exact for negative inputs."""
    z = np.asarray(z, dtype=float)
    max_power = int(exponents.max()) if exponents.size else 0
    # Powers 0..max of each input, then one gather per input: cheaper than z ** exponents for many samples.
    powers = np.ones((*z.shape, max_power + 1))
    for p in range(1, max_power + 1):
        powers[..., p] = powers[..., p - 1] * z
    out = np.ones((*z.shape[:-1], exponents.shape[0]))
    for j in range(exponents.shape[1]):
        out = out * powers[..., j, :][..., exponents[:, j]]
    return out


def model_to_dict(model: ModuleForceModel) -> dict[str, Any]:
    out: dict[str, Any] = {
        "kind": model.kind,
        "exponents": model.exponents.tolist(),
        "coefficients": model.coefficients.tolist(),
        "input_offset": model.input_offset.tolist(),
        "input_scale": model.input_scale.tolist(),
        "input_min": None if model.input_min is None else model.input_min.tolist(),
        "input_max": None if model.input_max is None else model.input_max.tolist(),
        "ridge_alpha": model.ridge_alpha,
        "dead": model.dead,
        "saturated": model.saturated,
        "stats": None,
    }
    if model.stats is not None:
        s = model.stats
        out["stats"] = {
            "rmse_n": _finite(s.rmse_n),
            "r2": _finite(s.r2),
            "heldout_rmse_n": _finite(s.heldout_rmse_n),
            "full_scale_n": _finite(s.full_scale_n),
            "n_samples": s.n_samples,
            "n_heldout": s.n_heldout,
            "candidates": {k: (float(v) if math.isfinite(v) else None) for k, v in s.candidates.items()},
            "n_rejected": s.n_rejected,
        }
    return out


def model_from_dict(data: Mapping[str, Any]) -> ModuleForceModel:
    exponents = np.asarray(data["exponents"], dtype=int).reshape(-1, N_CHANNELS)
    coefficients = np.asarray(data["coefficients"], dtype=float)
    if coefficients.shape != (3, exponents.shape[0]):
        raise CalibrationFormatError(
            f"force model coefficients have shape {coefficients.shape}, expected (3, {exponents.shape[0]})"
        )
    if np.any(exponents < 0):
        raise CalibrationFormatError("force model exponents must be non-negative")
    stats = None
    s = data.get("stats")
    if s is not None:
        for name in ("rmse_n", "r2", "heldout_rmse_n", "full_scale_n"):
            if not isinstance(s[name], list) or len(s[name]) != len(FORCE_AXES):
                raise CalibrationFormatError(f"force model stats {name} must hold one value per axis {FORCE_AXES}")
        stats = FitStatistics(
            rmse_n=_unfinite(s["rmse_n"]),  # type: ignore[arg-type]
            r2=_unfinite(s["r2"]),  # type: ignore[arg-type]
            heldout_rmse_n=_unfinite(s["heldout_rmse_n"]),  # type: ignore[arg-type]
            full_scale_n=_unfinite(s["full_scale_n"]),  # type: ignore[arg-type]
            n_samples=int(s["n_samples"]),
            n_heldout=int(s["n_heldout"]),
            candidates={k: float("nan") if v is None else float(v) for k, v in s.get("candidates", {}).items()},
            n_rejected=int(s.get("n_rejected", 0)),
        )
    model = ModuleForceModel(
        kind=str(data["kind"]),
        exponents=exponents,
        coefficients=coefficients,
        input_offset=np.asarray(data["input_offset"], dtype=float).reshape(N_CHANNELS),
        input_scale=np.asarray(data["input_scale"], dtype=float).reshape(N_CHANNELS),
        input_min=None if data.get("input_min") is None else np.asarray(data["input_min"], dtype=float).reshape(N_CHANNELS),
        input_max=None if data.get("input_max") is None else np.asarray(data["input_max"], dtype=float).reshape(N_CHANNELS),
        ridge_alpha=float(data.get("ridge_alpha", 0.0)),
        dead=bool(data.get("dead", False)),
        saturated=bool(data.get("saturated", False)),
        stats=stats,
    )
    if model.kind not in MODEL_KINDS:
        raise CalibrationFormatError(f"unknown force model kind {model.kind!r}")
    # The monomials must be those of the model's family: a stray exponent of 10,000 would overflow every force to NaN.
    if model.kind == "none":
        if np.any(exponents != 0):
            raise CalibrationFormatError("an uncalibrated force model has only the constant term")
    elif model.degree > _MAX_MODEL_DEGREE or not np.array_equal(exponents, model_exponents(model.kind, model.degree)):
        raise CalibrationFormatError(
            f"force model exponents are not those of a {model.kind} model of degree <= {_MAX_MODEL_DEGREE}"
        )
    for name in ("coefficients", "input_offset", "input_scale", "input_min", "input_max"):
        values = getattr(model, name)
        if values is not None and not np.isfinite(values).all():  # JSON null or NaN: the forces would be NaN
            raise CalibrationFormatError(f"force model {name} has non-finite values")
    if np.any(model.input_scale == 0):
        raise CalibrationFormatError("force model input_scale has zeros")
    if model.input_min is not None and model.input_max is not None and np.any(model.input_min > model.input_max):
        raise CalibrationFormatError("force model input_min exceeds input_max")
    return model


def _finite(values: Sequence[float] | np.ndarray) -> list[float | None]:
    # JSON has no NaN: an undefined statistic (R^2 of a constant axis) is stored as null.
    return [float(v) if math.isfinite(float(v)) else None for v in np.asarray(values, dtype=float).ravel()]


def _unfinite(values: Sequence[float | None]) -> tuple[float, ...]:
    return tuple(float("nan") if v is None else float(v) for v in values)
