"""Optoelectronic-to-force calibration: fit each module's counts -> (Fx, Fy, Fz) map against a reference sensor.

The input is a :class:`ForceRecording`: synchronised raw skin counts ``(T, 36, 4)`` and the reference load on
every module ``(T, 36, 3)`` newtons in the skin frame (what a reference force/torque sensor under the
indenter measured, attributed to the module the indenter was on), with the index of the loaded module and of
the load trial per frame. The recording starts with unloaded frames, which give the zero (tare) the models
are fitted relative to.

Per module, candidate models are fitted on a training split of the load trials and compared on the
held-out trials (a split by trial, not by frame: consecutive frames of one indentation are nearly identical
and would flatter the held-out error):

- ``affine``: ``F = A [d; 1]``, 3 x 5 least squares on the tared counts ``d``;
- ``polynomial``: every monomial of the scaled tared counts up to degree 2 or 3, ridge-regularised (the
  penalty strength is part of the candidate), which follows the optics' nonlinearity.

The lowest held-out RMSE wins (a more complex model must beat a simpler one by ``min_improvement``); the
winner is refitted on all the module's samples. Modules whose channels do not respond are flagged dead,
modules whose channels sit on a rail for much of the recording saturated; both report zero force.
"""

from __future__ import annotations

import errno
import json
import os
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from tokenize import TokenError
from typing import Any

import numpy as np

from calibration.errors import CalibrationFormatError, InsufficientDataError, SerialMismatchError, UnsupportedVersionError
from calibration.force_model import (
    FORCE_AXES,
    FitStatistics,
    ModuleForceModel,
    model_exponents,
    monomial_exponents,
    polynomial_features,
)
from calibration.model import ProcedureRecord, SkinCalibration, nominal_calibration, utc_now
from drivers.skin.base import COUNTS_MAX, N_CHANNELS, N_MODULES
from outputs import atomic_output

RECORDING_FORMAT = "vtac-force-recording"
RECORDING_VERSION = 1
UNLOADED = -1
#: the recording's arrays and the kind of number each must hold
_RECORDING_DTYPES: dict[str, type] = {
    "counts": np.integer, "reference_forces": np.floating, "loaded_module": np.integer, "trial": np.integer,
    "time_s": np.floating, "reference_wrench": np.floating,
}


# --------------------------------------------------------------------------------------------------------------
# Recording


@dataclass(frozen=True, eq=False)
class ForceRecording:
    """Synchronised raw counts and reference loads from a force-calibration session (``.npz`` on disk).

    Attributes
    ----------
    serial_number : str
        The skin that was recorded.
    counts : ndarray (T, 36, 4) uint16
        Raw photodetector counts, one skin frame per sample.
    reference_forces : ndarray (T, 36, 3) float64
        Reference load on each module, newtons, skin frame (zero on modules the indenter was not on).
    loaded_module : ndarray (T,) int
        Module under the indenter, ``-1`` for unloaded frames.
    trial : ndarray (T,) int
        Load trial (one indentation), ``-1`` for unloaded frames.
    time_s : ndarray (T,) float64
        Sample times, seconds (host monotonic clock, zero at the start).
    reference_wrench : ndarray (T, 6) float64
        The reference sensor's raw wrench in its own frame (N, N m); kept for audit.
    procedure : dict
        How the recording was made (JSON-serialisable).
    """

    serial_number: str
    counts: np.ndarray
    reference_forces: np.ndarray
    loaded_module: np.ndarray
    trial: np.ndarray
    time_s: np.ndarray
    reference_wrench: np.ndarray
    procedure: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        T = self.counts.shape[0] if self.counts.ndim == 3 else -1
        shapes = {
            "counts": (self.counts, (T, N_MODULES, N_CHANNELS)),
            "reference_forces": (self.reference_forces, (T, N_MODULES, 3)),
            "loaded_module": (self.loaded_module, (T,)),
            "trial": (self.trial, (T,)),
            "time_s": (self.time_s, (T,)),
            "reference_wrench": (self.reference_wrench, (T, 6)),
        }
        for name, (array, shape) in shapes.items():
            if np.shape(array) != shape:
                raise CalibrationFormatError(f"force recording: {name} has shape {np.shape(array)}, expected {shape}")

    @property
    def n_frames(self) -> int:
        return int(self.counts.shape[0])

    def save(self, path: str | os.PathLike[str], *, overwrite: bool = True) -> Path:
        """Write the recording as a compressed ``.npz`` (no pickled objects), atomically; over a file only with ``overwrite``."""
        path = Path(path)
        with atomic_output(path, overwrite=overwrite) as tmp, open(tmp, "wb") as handle:
            # a file object, not a name: numpy would append ".npz" to a name without it
            np.savez_compressed(
                handle,
                format=np.array(RECORDING_FORMAT),
                version=np.array(RECORDING_VERSION),
                serial_number=np.array(self.serial_number),
                counts=self.counts.astype(np.uint16),
                reference_forces=self.reference_forces.astype(np.float64),
                loaded_module=self.loaded_module.astype(np.int16),
                trial=self.trial.astype(np.int32),
                time_s=self.time_s.astype(np.float64),
                reference_wrench=self.reference_wrench.astype(np.float64),
                procedure=np.array(json.dumps(self.procedure)),
            )
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str], expected_serial: str | None = None) -> ForceRecording:
        """Read a recording written by :meth:`save`; raises on another format, version or skin."""
        if not Path(path).is_file():
            raise FileNotFoundError(errno.ENOENT, "no such force recording", str(path))
        try:
            data = np.load(path, allow_pickle=False)
            if not isinstance(data, np.lib.npyio.NpzFile):
                raise CalibrationFormatError(f"{path}: not a force recording (a bare array, not an archive)")
            with data:
                fields = {k: data[k] for k in data.files}
        except CalibrationFormatError:
            raise
        # A damaged archive fails in zipfile or zlib: BadZipFile, an unknown compression method
        # (NotImplementedError), a flag read as encryption (RuntimeError), a cut stream (EOFError, zlib.error);
        # a damaged member header in numpy's parser of it as Python (SyntaxError, TokenError).
        except (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError,
                SyntaxError, TokenError) as exc:
            raise CalibrationFormatError(f"{path}: not a force recording, or a damaged one ({exc})") from exc
        if fields.get("format", np.array("")).shape != () or str(fields.get("format")) != RECORDING_FORMAT:
            raise CalibrationFormatError(f"{path}: not a vtac force recording")
        version = fields.get("version", np.array(-1))
        if version.shape != () or not np.issubdtype(version.dtype, np.integer) or int(version) != RECORDING_VERSION:
            raise UnsupportedVersionError(
                f"{path}: force recording version {version.tolist()!r} is not supported (reads {RECORDING_VERSION})"
            )
        try:
            serial = str(fields["serial_number"].item())
            if expected_serial is not None and serial != expected_serial:
                raise SerialMismatchError(f"{path} is a recording of skin {serial!r}, not of skin {expected_serial!r}")
            arrays = {name: fields[name] for name in _RECORDING_DTYPES}
            procedure = json.loads(str(fields["procedure"].item()))
        except KeyError as exc:
            raise CalibrationFormatError(f"{path}: force recording lacks {exc}") from exc
        except (ValueError, json.JSONDecodeError) as exc:
            raise CalibrationFormatError(f"{path}: damaged force recording ({exc})") from exc
        for name, kind in _RECORDING_DTYPES.items():
            if not np.issubdtype(arrays[name].dtype, kind):
                raise CalibrationFormatError(f"{path}: force recording {name} is {arrays[name].dtype}, expected {kind.__name__}")
            if kind is np.floating and not np.isfinite(arrays[name]).all():
                raise CalibrationFormatError(f"{path}: force recording {name} holds non-finite values")
        if not isinstance(procedure, dict):
            raise CalibrationFormatError(f"{path}: force recording procedure is not a JSON object")
        try:
            recording = cls(
                serial_number=serial,
                counts=arrays["counts"],
                reference_forces=arrays["reference_forces"],
                loaded_module=arrays["loaded_module"].astype(int),
                trial=arrays["trial"].astype(int),
                time_s=arrays["time_s"],
                reference_wrench=arrays["reference_wrench"],
                procedure=procedure,
            )
        except CalibrationFormatError as exc:
            raise CalibrationFormatError(f"{path}: {exc}") from exc
        if np.any((recording.loaded_module < UNLOADED) | (recording.loaded_module >= N_MODULES)):
            raise CalibrationFormatError(f"{path}: force recording loaded_module outside {UNLOADED}..{N_MODULES - 1}")
        return recording


# --------------------------------------------------------------------------------------------------------------
# Fitting


@dataclass(frozen=True)
class ForceFitConfig:
    """Parameters of the force fit (counts, newtons, fractions)."""

    # Candidate models (kind, degree): affine; additive = per-channel powers (the optics maps each pair's
    # compression to its own count, and force is linear in the compressions); polynomial = all monomials.
    families: tuple[tuple[str, int], ...] = (("affine", 1), ("additive", 2), ("additive", 3), ("additive", 4), ("polynomial", 2))
    ridge_alphas: tuple[float, ...] = (1e-8, 1e-6, 1e-4, 1e-2)  # relative to the number of training samples
    heldout_fraction: float = 0.25  # of each module's load trials
    min_improvement: float = 0.02  # a more complex model must lower the held-out RMSE by this fraction
    dead_response_counts: float = 20.0  # a module whose channels move less than this under load is dead
    saturation_fraction: float = 0.10  # loaded samples with a railed channel above this -> saturated
    min_r2_normal: float = 0.9  # below this on Fz the module did not calibrate
    loaded_threshold_n: float = 0.05  # reference force norm above which a sample counts as loaded
    other_module_samples: float = 0.25  # zero-force samples from other modules' trials, per own sample
    outlier_sigmas: float = 6.0  # samples this many robust sigmas off a preliminary fit are dropped
    seed: int = 0


@dataclass(frozen=True)
class ForceFitResult:
    """What :func:`fit_force_calibration` produced: the calibration and a per-module table."""

    calibration: SkinCalibration
    models: tuple[ModuleForceModel, ...]

    def table(self) -> list[dict[str, Any]]:
        rows = []
        for i, m in enumerate(self.models):
            s = m.stats
            rows.append(
                {
                    "module": i,
                    "kind": m.label,
                    "usable": m.usable,
                    "dead": m.dead,
                    "saturated": m.saturated,
                    "rmse_n": None if s is None else list(s.rmse_n),
                    "r2": None if s is None else list(s.r2),
                    "heldout_rmse_n": None if s is None else list(s.heldout_rmse_n),
                    "heldout_fraction_fs": None if s is None else float(np.max(s.rmse_fraction_of_full_scale())),
                }
            )
        return rows


def tare_from_recording(recording: ForceRecording, min_frames: int = 10) -> np.ndarray:
    """Per-module zero ``(36, 4)`` counts: the mean of the recording's unloaded frames."""
    unloaded = recording.loaded_module == UNLOADED
    unloaded &= np.linalg.norm(recording.reference_forces, axis=2).max(axis=1) < 1e-9
    if int(unloaded.sum()) < min_frames:
        raise InsufficientDataError(f"force recording has {int(unloaded.sum())} unloaded frames, needs {min_frames} for the zero")
    return np.asarray(recording.counts[unloaded], dtype=float).mean(axis=0)


def fit_force_calibration(
    recording: ForceRecording,
    base: SkinCalibration | None = None,
    config: ForceFitConfig | None = None,
) -> ForceFitResult:
    """Fit every module's force model from a recording and return the updated calibration.

    Parameters
    ----------
    recording : ForceRecording
        Counts and reference loads; its serial number must match ``base``'s.
    base : SkinCalibration, optional
        Calibration to update (geometry is kept); nominal for the recording's skin if omitted.
    config : ForceFitConfig, optional

    Raises
    ------
    SerialMismatchError
        ``base`` is for another skin.
    InsufficientDataError
        No unloaded frames for the zero, no module has load trials, or no module could be calibrated.
    """
    config = config or ForceFitConfig()
    if base is None:
        base = nominal_calibration(recording.serial_number)
    elif base.serial_number != recording.serial_number:
        raise SerialMismatchError(f"recording is of skin {recording.serial_number!r}, calibration is for {base.serial_number!r}")
    tare = tare_from_recording(recording)
    rng = np.random.default_rng(config.seed)
    if not np.any(recording.loaded_module >= 0):
        raise InsufficientDataError("force recording has no loaded frames")
    models = tuple(_fit_module(recording, tare, m, config, rng) for m in range(N_MODULES))
    usable = [m for m in models if m.usable]
    if not usable:  # such a calibration reports zero force everywhere: a session would find no contact
        dead, saturated = sum(m.dead for m in models), sum(m.saturated for m in models)
        raise InsufficientDataError(
            f"no module could be calibrated ({dead} dead, {saturated} saturated, {N_MODULES - dead - saturated} without a "
            f"usable fit from {recording.n_frames} frames); record more load trials and steps"
        )
    details = {
        "recording_procedure": recording.procedure,
        "frames": recording.n_frames,
        "usable_modules": len(usable),
        "dead_modules": [i for i, m in enumerate(models) if m.dead],
        "saturated_modules": [i for i, m in enumerate(models) if m.saturated],
        "failed_modules": [i for i, m in enumerate(models) if m.kind == "none" and not m.dead and not m.saturated],
        "model_kinds": sorted({m.label for m in models}),
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in config.__dict__.items()},
    }
    if usable:
        heldout = np.array([m.stats.heldout_rmse_n for m in usable if m.stats is not None])
        details["mean_heldout_rmse_n"] = [float(v) for v in heldout.mean(axis=0)]
    calibration = base.with_force(models, tare, ProcedureRecord(utc_now(), "force-fit", details))
    return ForceFitResult(calibration=calibration, models=models)


def _module_samples(
    recording: ForceRecording, tare: np.ndarray, module: int, config: ForceFitConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tared counts, reference forces and a group id (trial) of the samples used for one module's fit."""
    own = recording.loaded_module == module
    unloaded = recording.loaded_module == UNLOADED
    others = np.flatnonzero(~own & ~unloaded)
    n_others = min(others.size, int(config.other_module_samples * max(int(own.sum()), 1)))
    chosen_others = rng.choice(others, size=n_others, replace=False) if n_others else np.zeros(0, dtype=int)
    index = np.concatenate([np.flatnonzero(own), np.flatnonzero(unloaded), chosen_others])
    delta = recording.counts[index, module].astype(float) - tare[module]
    forces = recording.reference_forces[index, module].astype(float)
    # Unloaded and other-module frames are grouped in blocks of 25 so the held-out split takes whole blocks.
    groups = recording.trial[index].astype(np.int64).copy()
    foreign = ~own[index]
    groups[foreign] = -1 - (np.arange(int(foreign.sum())) // 25)
    return delta, forces, groups


def _fit_module(
    recording: ForceRecording, tare: np.ndarray, module: int, config: ForceFitConfig, rng: np.random.Generator
) -> ModuleForceModel:
    delta, forces, groups = _module_samples(recording, tare, module, config, rng)
    raw = recording.counts[recording.loaded_module == module, module]
    loaded = np.linalg.norm(forces, axis=1) > config.loaded_threshold_n
    own_loaded_delta = delta[loaded & (groups >= 0)]
    if own_loaded_delta.shape[0] < 10:
        return ModuleForceModel.uncalibrated()  # not loaded enough to say anything: not calibrated, not dead

    railed_rows = np.any((raw <= 0) | (raw >= COUNTS_MAX), axis=1)
    response = np.percentile(own_loaded_delta, 99, axis=0) - np.percentile(own_loaded_delta, 1, axis=0)
    # Dead: emitters off (all counts zero) or channels that do not move under load. Saturated: channels on a
    # rail for much of the recording (a detector stuck at full scale counts as saturated, not dead).
    dead = bool(np.all(raw <= 0)) or (
        bool(np.max(np.abs(response)) < config.dead_response_counts) and not bool(np.all(raw >= COUNTS_MAX))
    )
    saturated = bool(raw.shape[0] and railed_rows.mean() > config.saturation_fraction) and not dead
    if dead or saturated:
        return ModuleForceModel.uncalibrated(dead=dead, saturated=saturated)

    # Railed samples carry no information about the load (the mapping is not invertible there).
    keep = ~np.any((delta + tare[module] <= 0) | (delta + tare[module] >= COUNTS_MAX), axis=1)
    delta, forces, groups = delta[keep], forces[keep], groups[keep]
    scale = np.maximum(np.std(delta, axis=0), 1.0)
    z = delta / scale
    # Gross outliers (a frame paired with the wrong reference reading) would dominate a least-squares fit:
    # drop samples far off a preliminary quadratic fit (robust sigma from the median absolute deviation).
    keep = _inliers(z, forces, config.outlier_sigmas)
    n_rejected = int((~keep).sum())
    delta, forces, groups, z = delta[keep], forces[keep], groups[keep], z[keep]

    heldout = _heldout_mask(groups, forces, config.heldout_fraction, rng)
    if heldout.sum() < 5 or (~heldout).sum() < 10:
        raise InsufficientDataError(f"module {module}: too few load trials for a held-out split")

    candidates, (alpha, kind, degree) = _select_model(z, forces, heldout, config, module)
    exponents = model_exponents(kind, degree)

    coef_split = _ridge(polynomial_features(z[~heldout], exponents), forces[~heldout], alpha)
    heldout_rmse = np.sqrt(np.mean((polynomial_features(z[heldout], exponents) @ coef_split.T - forces[heldout]) ** 2, axis=0))
    phi = polynomial_features(z, exponents)
    coef = _ridge(phi, forces, alpha)
    residual = phi @ coef.T - forces
    rmse = np.sqrt(np.mean(residual**2, axis=0))
    variance = np.var(forces, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        r2 = np.where(variance > 1e-12, 1.0 - np.mean(residual**2, axis=0) / variance, np.nan)
    stats = FitStatistics(
        rmse_n=tuple(float(v) for v in rmse),  # type: ignore[arg-type]
        r2=tuple(float(v) for v in r2),  # type: ignore[arg-type]
        heldout_rmse_n=tuple(float(v) for v in heldout_rmse),  # type: ignore[arg-type]
        full_scale_n=tuple(float(v) for v in np.max(np.abs(forces), axis=0)),  # type: ignore[arg-type]
        n_samples=int(z.shape[0]),
        n_heldout=int(heldout.sum()),
        candidates={k: v[0] for k, v in candidates.items()},
        n_rejected=n_rejected,
    )
    model = ModuleForceModel(
        kind=kind,
        exponents=exponents,
        coefficients=coef,
        input_offset=np.zeros(N_CHANNELS),
        input_scale=scale,
        ridge_alpha=alpha,
        input_min=z.min(axis=0),
        input_max=z.max(axis=0),
        stats=stats,
    )
    if not (np.isfinite(r2[2]) and r2[2] >= config.min_r2_normal):
        return ModuleForceModel.uncalibrated(stats=stats)
    return model


def _select_model(
    z: np.ndarray, forces: np.ndarray, heldout: np.ndarray, config: ForceFitConfig, module: int
) -> tuple[dict[str, tuple[float, int, float, str, int]], tuple[float, str, int]]:
    """Every candidate family's held-out RMSE, and the chosen (ridge alpha, kind, degree): the simplest within
    ``min_improvement`` of the best."""
    candidates: dict[str, tuple[float, int, float, str, int]] = {}  # name -> (held-out RMSE, n_features, alpha, kind, degree)
    for kind, degree in config.families:
        exponents = model_exponents(kind, degree)
        phi_train = polynomial_features(z[~heldout], exponents)
        phi_test = polynomial_features(z[heldout], exponents)
        if phi_train.shape[0] <= 2 * exponents.shape[0]:
            continue
        for alpha in (0.0,) if kind == "affine" else config.ridge_alphas:
            coef = _ridge(phi_train, forces[~heldout], alpha)
            rmse = float(np.sqrt(np.mean((phi_test @ coef.T - forces[heldout]) ** 2)))
            name = "affine" if kind == "affine" else f"{kind}{degree}(alpha={alpha:g})"
            candidates[name] = (rmse, exponents.shape[0], alpha, kind, degree)
    if not candidates:
        raise InsufficientDataError(f"module {module}: too few samples for any force model")

    best_name = min(candidates, key=lambda k: candidates[k][0])
    # Prefer the simplest model (fewest features, strongest regularisation) within min_improvement of the best.
    for name in sorted(candidates, key=lambda k: (candidates[k][1], -candidates[k][2])):
        if candidates[name][0] <= candidates[best_name][0] * (1 + config.min_improvement):
            best_name = name
            break
    _, _, alpha, kind, degree = candidates[best_name]
    return candidates, (alpha, kind, degree)


def _inliers(z: np.ndarray, forces: np.ndarray, sigmas: float) -> np.ndarray:
    exponents = monomial_exponents(2)
    phi = polynomial_features(z, exponents)
    if phi.shape[0] <= 2 * phi.shape[1]:
        return np.ones(z.shape[0], dtype=bool)
    residual = np.linalg.norm(phi @ _ridge(phi, forces, 1e-6).T - forces, axis=1)
    sigma = 1.4826 * float(np.median(np.abs(residual - np.median(residual))))
    return np.asarray(residual <= np.median(residual) + sigmas * max(sigma, 1e-3))


def _heldout_mask(groups: np.ndarray, forces: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Hold out whole groups (load trials, blocks of zero-force frames): about ``fraction`` of each kind.

    The trial with the largest load always stays in training: the held-out error should measure how well a
    model interpolates within the calibrated range, not how it extrapolates beyond the largest load.
    """
    mask = np.zeros(groups.size, dtype=bool)
    magnitude = np.linalg.norm(forces, axis=1)
    for kind in (groups >= 0, groups < 0):
        ids = np.unique(groups[kind])
        if ids.size < 2:
            continue
        n_out = max(1, int(round(fraction * ids.size)))
        candidates = ids
        if kind is not None and ids.size > n_out + 1 and np.any(kind & (magnitude > 0)):
            largest = groups[kind][int(np.argmax(magnitude[kind]))]
            candidates = ids[ids != largest]
        out = rng.choice(candidates, size=min(n_out, candidates.size), replace=False)
        mask |= kind & np.isin(groups, out)
    return mask


def _ridge(phi: np.ndarray, y: np.ndarray, alpha: float) -> np.ndarray:
    """Ridge least squares ``(3, n_features)``; the constant term (column 0) is not penalised.

    ``alpha`` is relative to the number of samples, so its meaning does not depend on the recording length.
    """
    if alpha == 0.0:
        coef, *_ = np.linalg.lstsq(phi, y, rcond=None)
        return np.asarray(coef.T)
    penalty = np.full(phi.shape[1], alpha * phi.shape[0])
    penalty[0] = 0.0
    gram = phi.T @ phi + np.diag(penalty)
    return np.asarray(np.linalg.solve(gram, phi.T @ y).T)


def summarize_fit(result: ForceFitResult) -> str:
    """Readable per-module table of a force fit."""
    lines = [
        f"{'mod':>3} {'model':<12} {'flags':<10} "
        + " ".join(f"{'RMSE ' + a:>9}" for a in FORCE_AXES)
        + " "
        + " ".join(f"{'R2 ' + a:>7}" for a in FORCE_AXES)
        + f" {'held-out %FS':>12}"
    ]
    for row in result.table():
        flags = ",".join(f for f in ("dead", "saturated") if row[f]) or ("" if row["usable"] else "failed")
        if row["rmse_n"] is None:
            lines.append(f"{row['module']:>3} {row['kind']:<12} {flags:<10}")
            continue
        lines.append(
            f"{row['module']:>3} {row['kind']:<12} {flags:<10} "
            + " ".join(f"{v:>9.4f}" for v in row["rmse_n"])
            + " "
            + " ".join(f"{v:>7.4f}" for v in row["r2"])
            + f" {100 * row['heldout_fraction_fs']:>11.2f}%"
        )
    return "\n".join(lines)
