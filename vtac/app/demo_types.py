"""The demo's settings, its constants and its results: what the runner (:mod:`vtac.app.demo`) and the
report (:mod:`vtac.app.report`) share, depending on neither."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.sim.objects import builtin_object_names
from exploration.errors import ConfigError
from recognition.cache import default_cache_dir

#: the seed's figures on its 15 real objects (Falco et al. 2019, Tables V-VII), fractions
SEED_FIGURES = {
    "cmr_5nn": 0.773,
    "tl_cmr_svm_rbf": 0.947,
    "tl_cmr_3nn": 0.893,
    "monomodal_visual": 0.987,
    "monomodal_tactile": 0.947,
}

#: the demo's models; the first is the one whose answer the live recognition gives
MODELS = ("touch-bridge-gfk", "tl-cmr-plus", "cmr", "tl-cmr")
PRIMARY_MODEL = MODELS[0]

STEP_CAMERA = "camera: visual dataset"
STEP_TOUCHES = "arm + skin: unlabelled touches"
STEP_TRAINING = "training"
STEP_LIVE = "live sessions"


@dataclass(frozen=True)
class DemoSettings:
    """What the demo does; :meth:`defaults` gives the full and the quick variant."""

    objects: tuple[str, ...]  # objects recognised live
    output: Path
    seed: int = 0
    views: int = 40  # visual clouds per object
    poses: int = 2  # placements of each object seen by the camera
    touches: int = 2  # unlabelled tactile explorations per object for the transfer
    step: float = 0.01  # grid step of the live sessions, metres
    training_step: float = 0.03  # grid step of the unlabelled explorations, metres
    workers: int = 1
    cv_folds: int = 10
    catalog: tuple[str, ...] | None = None  # objects learnt (seen and touched); None: the 15 built-ins
    dimension: int = 27  # subspace dimension of both GFK transfers (the seed's d)
    cache: Path | None = None  # descriptor cache root (recognition.cache); None: describe every cloud anew
    #: anytime recognition of the live sessions: stop once the answer's top class reaches this probability
    #: (docs/anytime.md); None presses the whole grid, as the seed does (``vtac demo --full-grid``)
    stop_at: float | None = 0.8
    min_presses: int = 5
    strategy: str = "active"  # press order of the live sessions: "grid" (serpentine) or "active" (coarse to fine)
    arm: str = "auto"  # where the simulated arm runs (CellOptions.arm); "fri": behind the simulated KRC, via the FRI driver
    calibration_places: int = 6  # ball places of the camera calibration (3 to 6)
    recalibrate: bool = False  # measure the cell again even when an earlier run's calibration is there

    def catalog_names(self) -> list[str]:
        names = builtin_object_names()
        return list(self.catalog) if self.catalog is not None else names

    @classmethod
    def defaults(
        cls,
        objects: Sequence[str],
        output: str | os.PathLike[str],
        *,
        quick: bool = False,
        seed: int = 0,
        workers: int | None = None,
        stop_at: float | None = 0.8,
        strategy: str = "active",
        arm: str = "auto",
        recalibrate: bool = False,
    ) -> DemoSettings:
        workers = workers or max(1, os.cpu_count() or 1)
        # The visual dataset of a seed is the same every run: its equalized clouds and descriptors come from
        # the project's descriptor cache after the first run (as for vtac evaluate).
        cache = default_cache_dir()
        if quick:
            return cls(
                tuple(objects),
                Path(output),
                seed,
                views=6,
                poses=2,
                touches=1,
                step=0.02,
                training_step=0.04,  # 152 presses for the 15 objects (249 on 3 cm): the quick run's main cost
                workers=workers,
                cv_folds=4,
                dimension=10,  # GFK needs d + 1 target clouds: 15 here
                cache=cache,
                stop_at=stop_at,
                strategy=strategy,
                arm=arm,
                calibration_places=3,
                recalibrate=recalibrate,
            )
        # The unlabelled touches use a 3 cm grid (the 5 cm skin still overlaps itself between vertices; about
        # a ninth of the presses of the seed's 1 cm); the live session, the one recognised, uses the seed's 1 cm.
        return cls(tuple(objects), Path(output), seed, views=40, poses=2, touches=2, step=0.01, training_step=0.03,
                   workers=workers, cache=cache, stop_at=stop_at, strategy=strategy, arm=arm,
                   recalibrate=recalibrate)


def resolve_objects(choice: str, seed: int) -> tuple[str, ...]:
    """``NAME``, ``random`` (one, for the seed) or ``all``."""
    names = builtin_object_names()
    if choice == "all":
        return tuple(names)
    if choice == "random":
        return (names[int(np.random.default_rng([seed, 7]).integers(len(names)))],)
    if choice not in names:
        raise ConfigError(f"unknown object {choice!r}; choose one of {', '.join(names)}, random or all")
    return (choice,)


def random_pose(seed: Sequence[int]) -> tuple[float, float, float]:
    """A pose on the simulated table in front of the robot: x, y (m) and yaw (rad)."""
    rng = np.random.default_rng(list(seed))
    return (float(rng.uniform(0.50, 0.60)), float(rng.uniform(-0.05, 0.05)), float(rng.uniform(-math.pi, math.pi)))




@dataclass
class Dataset:
    """Clouds of one modality by label, with every descriptor of each cloud (``features[label][k][name]``) and its
    geometry (``geometries[label][k]``, a :class:`recognition.geometry.CloudGeometry`)."""

    clouds: dict[str, list[np.ndarray]]
    features: dict[str, list[dict[str, np.ndarray]]]
    geometries: dict[str, list[Any]] = field(default_factory=dict)

    def __len__(self) -> int:
        return sum(len(v) for v in self.clouds.values())

    def matrices(self) -> tuple[dict[str, np.ndarray], list[str]]:
        """``(descriptor name -> (n, dim), labels)`` in label order."""
        rows = [(label, f) for label in self.clouds for f in self.features[label]]
        names = list(rows[0][1]) if rows else []
        return {name: np.vstack([f[name] for _, f in rows]) for name in names}, [label for label, _ in rows]


@dataclass
class Trained:
    """The trained models (by :data:`MODELS` name) and the accuracy tables on the demo's data."""

    models: dict[str, Any]
    table: Any  # recognition.reporting.Evaluation: the seed's CLUE, no transfer and GFK, every classifier
    plus: Any  # recognition.reporting.Evaluation: tl-cmr-plus, one cell with its bootstrap CI
    monomodal: Any  # recognition.reporting.Evaluation: k-fold on the visual clouds (CLUE)
    bridge: Any = None  # recognition.reporting.Evaluation: touch-bridge, one cell with its bootstrap CI


@dataclass
class LiveResult:
    """One live recognition."""

    truth: str
    pose: tuple[float, float, float]
    cloud: np.ndarray
    session: Path
    vertices: int
    duration_s: float
    sim_duration_s: float | None
    predictions: dict[str, dict[str, Any]]  # model name -> {"label", "score", "scores"}
    geometry: Any = None  # recognition.geometry.CloudGeometry of the live cloud (its session's)
    presses: int | None = None  # presses made (fewer than ``vertices`` after an early stop)
    posteriors: list[dict[str, Any]] = field(default_factory=list)  # the answer's posterior after every press

    @property
    def stopped_early(self) -> bool:
        return self.presses is not None and self.presses < self.vertices

    @property
    def robot_seconds_saved(self) -> float | None:
        """Arm time the early stop saved: the presses not made, at this session's mean time per press (s)."""
        if not self.stopped_early or not self.sim_duration_s or not self.presses:
            return None
        return self.sim_duration_s / self.presses * (self.vertices - self.presses)


@dataclass
class DemoResult:
    settings: DemoSettings
    visual: dict[str, list[np.ndarray]]
    tactile: dict[str, list[np.ndarray]]
    live: list[LiveResult]
    table: Any  # recognition.reporting.Evaluation: the seed's pipelines on the unlabelled tactile clouds
    monomodal: Any  # recognition.reporting.Evaluation, k-fold on the visual clouds
    plus: Any = None  # recognition.reporting.Evaluation: tl-cmr-plus on the unlabelled tactile clouds
    bridge: Any = None  # recognition.reporting.Evaluation: touch-bridge on the unlabelled tactile clouds
    timings: dict[str, float] = field(default_factory=dict)  # wall time of each step, seconds
    work: dict[str, float] = field(default_factory=dict)  # wall time spent in the worker processes by kind, seconds
    cpu: dict[str, float] = field(default_factory=dict)  # CPU time of the same work (with the simulators' processes), s
    sessions: list[dict[str, Any]] = field(default_factory=list)  # the unlabelled explorations
    report: Path | None = None
    cell_calibration: dict[str, Any] = field(default_factory=dict)  # vtac.app.cellcal.calibrate_cell's summaries

    @property
    def live_accuracy(self) -> dict[str, float]:
        out = {}
        for model in MODELS:
            hits = [r.predictions[model]["label"] == r.truth for r in self.live]
            out[model] = float(np.mean(hits)) if hits else float("nan")
        return out


StepCallback = Callable[[str, int, int], None]  # (step description, done, total)
