"""The end-to-end demonstration on the simulated devices (``vtac demo``).

It follows the seed's experiment (Falco et al. 2019, Sec. VI) on the embedded
simulated world, through the real drivers and protocols:

1. the simulated RGB-D camera captures the visual dataset of the 15 built-in
   objects (views over two placements each, clouds in the camera's frame);
2. the simulated arm and skin explore every object a few times, at random
   poses, giving unlabelled tactile clouds; four models are trained:
   ``touch-bridge-gfk`` (:mod:`recognition.bridge`: the visual clouds explored
   virtually by the cell's skin on the live sessions' grid, metric touch-shape
   features, a GFK fitted with the unlabelled touches, RBF SVM), the improved ``tl-cmr-plus``
   (:mod:`recognition.improved`), and for the paper-style comparison the seed's
   CMR (visual clouds only) and the seed's TL-CMR (CLUE + GFK, with the
   unlabelled tactile clouds);
3. the chosen object is put on the table at a new pose and explored once more as
   a live session; every model recognises its cloud (``touch-bridge-gfk`` is the answer);
4. a report (Markdown and HTML, PNG figures) is written.

Every cloud carries its geometry (:class:`recognition.geometry.CloudGeometry`): a
camera view the table plane its segmentation removed and the camera's position, a
tactile cloud its session's table, skin, grid and press policy; touch-bridge's
touch-shape descriptor reads it (the other descriptors read the points alone).

Steps 1 and 2 share one pool of ``workers`` processes: every job describes the
clouds it made (one equalization per cloud for all the descriptors that equalize,
the raw cloud and its geometry for touch-shape) before it returns, so no cloud is
equalized or described twice and no core waits for a step's last job while
another step has work. Labels of the tactile clouds are used only to score, never
to fit.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from exploration.config import ObjectConfig, SessionConfig
from exploration.errors import ConfigError, ExplorationError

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
        from drivers.sim.objects import builtin_object_names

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
        from recognition.cache import default_cache_dir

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
                training_step=0.03,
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
    from drivers.sim.objects import builtin_object_names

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


# ------------------------------------------------------------------------------------ the models


def live_cell_geometry(step: float) -> Any:
    """What a live session of the demo will know of its cloud's cell (:func:`exploration.sessiondir.cloud_geometry`):
    the skin at the session's contact threshold, the grid ``step``, the press policy; no table plane yet."""
    from exploration.sessiondir import cloud_geometry
    from exploration.table import TableFit

    config = SessionConfig().replace(grid__step=step)
    return cloud_geometry(config, TableFit(np.zeros(0, dtype=bool), None, None, "none"))


def bridge_config(step: float, dimension: int | None = None) -> Any:
    """touch-bridge adapted to the cell of the clouds it recognises: the live sessions' skin, press and ``step`` grid.

    The unlabelled touches may be on a coarser grid than the live session; the visual clouds are explored
    virtually on the grid of the cloud to recognise, so ``grid_step`` is the live one, set explicitly (the
    adaptation keeps an explicit parameter), and the skin's layout, contact threshold and press policy come from
    the live session's geometry (:func:`recognition.bridge.adapt_to_targets`). The GFK's subspace dimension is
    :data:`recognition.bridge.GFK_DIMENSION`, or the demo's ``dimension`` when smaller.
    """
    from recognition.bridge import GFK_DIMENSION
    from recognition.pipeline import make_config, pipeline_entry

    config = make_config(
        "touch-bridge-gfk", descriptor_params={"grid_step": float(step)},
        transfer_params={"n_components": min(GFK_DIMENSION, dimension or GFK_DIMENSION)},
    )
    return pipeline_entry(config.type).adapt(config, [live_cell_geometry(step)])


def model_configs(dimension: int = 27, step: float = 0.01) -> dict[str, Any]:
    """The demo's pipeline configurations by model name (:data:`MODELS`), GFK with subspace dimension ``dimension``,
    touch-bridge on the live sessions' grid ``step`` (m)."""
    from recognition.improved import plus_config
    from recognition.pipeline import make_config

    return {
        "touch-bridge-gfk": bridge_config(step, dimension),
        "tl-cmr-plus": plus_config(transfer_params={"n_components": dimension}),
        "cmr": make_config("cmr"),
        "tl-cmr": make_config("tl-cmr", transfer_params={"n_components": dimension}),
    }


@dataclass(frozen=True)
class DescriptorGroup:
    """Descriptors computed from the same cloud: equalized by ``equalizer`` (None: the raw cloud)."""

    descriptors: dict[str, Any]
    equalizer: Any | None
    uses_geometry: bool  # whether a descriptor of the group reads the clouds' geometries


def role_descriptors(configs: Mapping[str, Any], role: str) -> list[DescriptorGroup]:
    """The descriptors the models need for clouds of ``role`` ("source": visual, "target": tactile), grouped by
    equalization, in the models' order.

    One descriptor per name: the seed's CMR and TL-CMR share CLUE. One equalized cloud serves every descriptor
    of a group (CLUE and modal-clue share the MLS equalization; touch-shape takes the raw cloud).
    """
    from recognition.pipeline import make_equalizer, pipeline_entry

    groups: dict[tuple[Any, ...], tuple[Any, dict[str, Any]]] = {}
    owner: dict[str, tuple[Any, ...]] = {}
    for config in configs.values():
        key = (config.equalize, tuple(sorted(config.equalizer_params.items())) if config.equalize else ())
        descriptor = pipeline_entry(config.type).make_descriptor(config, role)
        if owner.setdefault(config.descriptor, key) != key:
            raise ConfigError(f"the demo's models equalize {role} clouds for {config.descriptor!r} in two ways")
        _, descriptors = groups.setdefault(key, (make_equalizer(config), {}))
        known = descriptors.setdefault(config.descriptor, descriptor)
        if known.get_params() != descriptor.get_params():
            raise ConfigError(f"the demo's models describe {role} clouds with two different {config.descriptor!r}")
    return [
        DescriptorGroup(descriptors, equalizer, any(getattr(d, "uses_geometry", False) for d in descriptors.values()))
        for equalizer, descriptors in groups.values()
    ]


def describe_clouds(
    clouds: Sequence[np.ndarray],
    role: str,
    dimension: int = 27,
    cache: str | os.PathLike[str] | None = None,
    *,
    step: float = 0.01,
    geometries: Sequence[Any] | None = None,
) -> dict[str, np.ndarray]:
    """Every descriptor the demo's models (:func:`model_configs` of ``dimension`` and ``step``) need of raw clouds in
    ``role``, ``name -> (n, dim)``, in this process.

    ``cache``: root of a :class:`recognition.cache.DescriptorCache` to read and fill, or None. ``geometries``: one
    :class:`recognition.geometry.CloudGeometry` (or None) per cloud, given to the descriptors that read it, and so
    part of their cache keys (:func:`recognition.features.compute_descriptors`); the others are described and
    cached from the points alone, as before.
    """
    from recognition.cache import DescriptorCache
    from recognition.features import compute_descriptors

    store = None if cache is None else DescriptorCache(cache)
    out: dict[str, np.ndarray] = {}
    for group in role_descriptors(model_configs(dimension, step), role):
        out.update(compute_descriptors(clouds, group.descriptors, group.equalizer, workers=1, cache=store,
                                       geometries=geometries if group.uses_geometry else None))
    return out


def view_geometry(view: Any) -> Any:
    """The :class:`recognition.geometry.CloudGeometry` of a :class:`drivers.sim.camera.CapturedView`: the camera, the
    cloud's frame, the table plane the segmentation removed, the camera's position and pose (as ``vtac capture``
    writes it)."""
    from recognition.geometry import CloudGeometry

    pose = np.eye(4) if view.frame == "camera" else view.T_base_camera
    return CloudGeometry.of_camera_view(view.frame, view.table_normal, view.table_offset, pose)


# ------------------------------------------------------------------------------- worker processes


def _cpu_seconds() -> float:
    """CPU time of this process (all its threads) and of its finished children (the simulated devices' processes), seconds."""
    import resource

    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def _capture_job(
    name: str, views: int, poses: int, seed: int, directory: str, dimension: int, cache: str | None, model_step: float
) -> dict[str, Any]:
    """Capture one object's visual clouds, write them with their geometry sidecars (as ``vtac capture`` does),
    describe them as source clouds (touch-bridge's on the grid ``model_step``)."""
    from drivers.sim.camera import capture_object_views
    from recognition.clouds import write_cloud
    from recognition.geometry import write_geometry

    started, cpu_started = time.monotonic(), _cpu_seconds()
    clouds, geometries = [], []
    for view in capture_object_views(name, views, poses, seed, "camera"):
        path = Path(directory) / name / f"{view.index:03d}.pcd"
        geometry = view_geometry(view)
        write_cloud(path, view.points)
        write_geometry(path, geometry)
        clouds.append(view.points)
        geometries.append(geometry)
    captured, cpu_captured = time.monotonic(), _cpu_seconds()
    features = describe_clouds(clouds, "source", dimension, cache, step=model_step, geometries=geometries)
    return {"name": name, "clouds": clouds, "geometries": geometries, "features": features,
            "seconds": {"camera": captured - started, "descriptors": time.monotonic() - captured},
            "cpu_seconds": {"camera": cpu_captured - cpu_started, "descriptors": _cpu_seconds() - cpu_captured}}


def cell_file(settings: DemoSettings) -> Path:
    """Where the demo keeps its cell's calibration (the table plane, the camera pose): beside the descriptor cache,
    measured on the first run and loaded by later ones (the same simulated cell); in the output without a cache."""
    if settings.cache is None:
        return Path(settings.output) / "calibration" / "cell.json"
    # One file per simulated cell: its [sim] set-up (skin, mounting, imperfections) names it.
    sim = json.dumps(dataclasses.asdict(SessionConfig().sim), sort_keys=True)
    return Path(settings.cache) / "cell" / f"sim-cell-{hashlib.sha256(sim.encode()).hexdigest()[:12]}.json"


def wait_for_cell(path: Path, timeout_s: float = 600.0) -> None:
    """Until the cell calibration the demo runs in the background is written (its summary comes last)."""
    from vtac.app.cellcal import FAILED_NAME, SUMMARY_NAME

    deadline = time.monotonic() + timeout_s
    while not path.with_name(SUMMARY_NAME).is_file():
        failed = path.with_name(FAILED_NAME)
        if failed.is_file():
            raise ExplorationError(f"the cell calibration failed: {failed.read_text().strip()}")
        if time.monotonic() > deadline:
            raise ExplorationError(f"no cell calibration at {path} after {timeout_s:.0f} s")
        time.sleep(0.2)


def session_config(
    name: str, pose: tuple[float, float, float], seed: int, step: float, order: str = "serpentine",
    cell: Path | None = None, arm: str = "auto",
) -> SessionConfig:
    """A live session on the demo's cell: the table and the camera as the cell calibration ``cell`` measured them
    (the grid is planned from the camera's view of the object); ``arm``: where the simulated arm runs
    (``fri``: behind the simulated KRC, through the FRI driver)."""
    config = SessionConfig(seed=seed, object=ObjectConfig(name=name, pose=pose)).replace(
        grid__step=step, grid__order=order, sim__arm_runner=arm
    )
    return config.replace(cell_calibration=str(cell)) if cell is not None else config.replace(table__height=0.0)


def _path(value: str | None) -> Path | None:
    return None if value is None else Path(value)


def _explore_job(
    name: str, pose: tuple[float, float, float], seed: int, step: float, directory: str, dimension: int,
    model_step: float, anytime: tuple[str, float, int, str] | None = None, cell: str | None = None, arm: str = "auto",
) -> dict[str, Any]:
    """Explore one object (simulated arm and skin through the real drivers) on a ``step`` grid, describe the cloud as a
    target cloud with its session's geometry (touch-bridge's descriptor as the models of ``model_step`` take it).

    ``anytime`` (model file, stop probability, minimum presses, strategy): a live session recognised as it goes,
    stopped by the rule (``exploration.anytime``)."""
    from exploration.session import run_session
    from vtac.app.cell import session_devices

    if cell is not None:
        wait_for_cell(Path(cell))
    started, cpu_started = time.monotonic(), _cpu_seconds()
    recognizer = None
    if anytime is not None:
        from exploration.grid import STRATEGY_ORDERS
        from recognition.model_io import load_model

        recognizer = load_model(anytime[0])
        config = session_config(name, pose, seed, step, STRATEGY_ORDERS[anytime[3]], _path(cell), arm)
    else:
        config = session_config(name, pose, seed, step, cell=_path(cell), arm=arm)
    runner = _anytime_runner(recognizer, config, anytime[1:3] if anytime else None)
    with session_devices(config) as devices:
        result = run_session(config, devices, directory, anytime=runner)
    if result.abort is not None:
        raise ExplorationError(f"exploration of {name} aborted: {result.abort}")
    if len(result.cloud_points) == 0:
        raise ExplorationError(f"the exploration of {name} gave no contact point")
    explored, cpu_explored = time.monotonic(), _cpu_seconds()
    features = describe_clouds([result.cloud_points], "target", dimension, step=model_step, geometries=[result.geometry])
    return {**result.summary(), "name": name, "cloud_points": result.cloud_points, "geometry": result.geometry,
            "features": {key: value[0] for key, value in features.items()},
            "posteriors": [p.to_dict() for p in result.posteriors], "completed": result.completed,
            "seconds": {"arm + skin": explored - started, "descriptors": time.monotonic() - explored},
            "cpu_seconds": {"arm + skin": cpu_explored - cpu_started, "descriptors": _cpu_seconds() - cpu_explored}}


def _anytime_runner(recognizer: Any, config: SessionConfig, rule: tuple[float, int] | None,
                    on_update: Callable[[Any], None] | None = None) -> Any:
    """The anytime recognizer of a live session (None without a model or a rule)."""
    if recognizer is None or rule is None:
        return None
    from exploration.anytime import AnytimeRecognizer, StopRule

    return AnytimeRecognizer(recognizer, config, StopRule(rule[0], rule[1]), on_update=on_update)


def grid_vertices(name: str, yaw: float, step: float) -> int:
    """About how many vertices a session plans over an object at ``yaw`` (its rotated box / step): its cost, for ordering."""
    from drivers.sim.objects import builtin_object

    low, high = (np.asarray(v, dtype=float) for v in builtin_object(name).bounds)
    length, width = (high - low)[:2]
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    return int((math.floor((length * c + width * s) / step) + 1) * (math.floor((length * s + width * c) / step) + 1))


@dataclass(frozen=True)
class _Job:
    step: str  # the progress step it counts for
    key: tuple[Any, ...]
    function: Callable[..., dict[str, Any]]
    args: tuple[Any, ...]


def _single_threaded_worker() -> None:
    """Pool initializer: one BLAS/OpenMP thread per process, for the libraries loaded now and the ones loaded later.

    The jobs already fill every core, one process each; a second BLAS thread per process only spins. Measured
    on the camera's views (a (307200, 3) x (3, 3) product per frame): 0.20 CPU-s per view with OpenBLAS's two
    threads, 0.084 with one.
    """
    from threadpoolctl import threadpool_limits

    for variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[variable] = "1"
    threadpool_limits(limits=1)


def _run_jobs(jobs: Sequence[_Job], workers: int) -> Iterator[tuple[_Job, dict[str, Any]]]:
    """Run the jobs in the given order, ``workers`` processes at a time (``workers`` = 1: in this process, one after
    the other); yield ``(job, result)`` as each finishes."""
    if workers <= 1 or len(jobs) <= 1:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            for job in jobs:
                yield job, job.function(*job.args)
        return
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), initializer=_single_threaded_worker) as pool:
        pending: dict[Future[dict[str, Any]], _Job] = {pool.submit(job.function, *job.args): job for job in jobs}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield pending.pop(future), future.result()
        except BaseException:
            for future in pending:
                future.cancel()
            raise


# ---------------------------------------------------------------------------------------- the demo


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


def _predictions(models: Mapping[str, Any], features: Mapping[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """What every model recognises from one cloud's descriptors."""
    out = {}
    for name, model in models.items():
        p = model.predict_features(np.asarray(features[model.config.descriptor])[None, :])
        scores = dict(zip(p.classes, (float(v) for v in p.scores[0]), strict=True))
        out[name] = {"label": p.labels[0], "score": scores[p.labels[0]], "scores": scores}
        if p.probabilities is not None and p.unknown is not None and p.rejected is not None:
            # A calibrated model (the answer with an early stop): its probability and the unknown-object score.
            row = p.per_cloud()[0]
            out[name].update(label=row["decision"], confidence=row["confidence"], unknown=row["unknown"])
    return out


class Demo:
    """Runs the demonstration step by step; ``step`` reports progress, ``live_view`` wraps the live sessions.

    Parameters
    ----------
    settings
        What to do.
    step
        Called as ``step(description, done, total)`` while a step advances; the visual dataset and
        the unlabelled touches advance together (one pool of processes).
    live_view
        ``live_view(skin, beta)`` returns a context manager with an ``update(progress)``
        method (e.g. :class:`exploration.view.LiveView`), or None for no view.
    posterior
        Called with the answer's :class:`exploration.anytime.Posterior` after every press of a live
        session explored in this process (one object), to show it as the presses go.
    """

    def __init__(
        self, settings: DemoSettings, step: StepCallback | None = None, live_view: Callable[[Any, float], Any] | None = None,
        posterior: Callable[[Any], None] | None = None,
    ) -> None:
        self.settings = settings
        self._step = step or (lambda description, done, total: None)
        self._live_view = live_view
        self._on_posterior = posterior
        self.work: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self.sessions: list[dict[str, Any]] = []

    def _count_work(self, result: Mapping[str, Any]) -> None:
        for totals, seconds in ((self.work, result["seconds"]), (self.cpu, result["cpu_seconds"])):
            for kind, value in seconds.items():
                totals[kind] = totals.get(kind, 0.0) + value

    # -- 1 and 2. visual dataset and unlabelled tactile clouds, described
    def gather(self) -> tuple[Dataset, Dataset]:
        """Capture the visual dataset and explore every object ``touches`` times; every cloud described."""
        from drivers.sim.objects import builtin_object_names
        from recognition.clouds import write_cloud
        from recognition.geometry import write_geometry

        s = self.settings
        names = s.catalog_names()
        numbers = {n: i for i, n in enumerate(builtin_object_names())}
        cache = None if s.cache is None else str(s.cache)
        captures = [_Job(STEP_CAMERA, (name,), _capture_job,
                         (name, s.views, s.poses, s.seed, str(s.output / "visual"), s.dimension, cache, s.step))
                    for name in names]
        touches = []
        for name in names:
            number = numbers[name]
            for touch in range(s.touches):
                pose = random_pose((s.seed, number, touch, 1))
                directory = s.output / "sessions" / "training" / f"{name}-{touch}"
                touches.append(_Job(STEP_TOUCHES, (name, touch), _explore_job,
                                    (name, pose, s.seed * 1000 + number * 10 + touch, s.training_step, str(directory),
                                     s.dimension, s.step, None, str(cell_file(s)), s.arm)))
        # Longest first, so that the pool's last jobs are short: the captures (every view and its descriptors),
        # then the sessions by their planned vertices. Two jobs per core with both kinds mixed was measured
        # slower (docs/demo.md): a session's three processes (controller, arm, skin) exchange every control
        # cycle and lose time beside a computing job.
        touches.sort(key=lambda job: -grid_vertices(job.args[0], job.args[1][2], s.training_step))
        done = {STEP_CAMERA: 0, STEP_TOUCHES: 0}
        total = {STEP_CAMERA: len(captures), STEP_TOUCHES: len(touches)}
        for description in done:
            self._step(description, 0, total[description])
        captured: dict[str, dict[str, Any]] = {}
        explored: dict[tuple[str, int], dict[str, Any]] = {}
        for job, result in _run_jobs([*captures, *touches], s.workers):
            self._count_work(result)
            if job.step == STEP_CAMERA:
                captured[job.key[0]] = result
            else:
                explored[job.key] = result
            done[job.step] += 1
            self._step(job.step, done[job.step], total[job.step])
        visual = Dataset(
            {name: captured[name]["clouds"] for name in names},
            {name: [{k: v[i] for k, v in captured[name]["features"].items()} for i in range(len(captured[name]["clouds"]))]
             for name in names},
            {name: captured[name]["geometries"] for name in names},
        )
        tactile = Dataset({}, {}, {})
        for name in names:
            for touch in range(s.touches):
                summary = explored[(name, touch)]
                cloud = summary["cloud_points"]
                path = s.output / "tactile" / name / f"{touch:03d}.pcd"
                write_cloud(path, cloud)
                write_geometry(path, summary["geometry"])
                tactile.clouds.setdefault(name, []).append(cloud)
                tactile.features.setdefault(name, []).append(summary["features"])
                tactile.geometries.setdefault(name, []).append(summary["geometry"])
                self.sessions.append({"object": name, "touch": touch, "vertices": summary["vertices"],
                                      "points": summary["points"], "duration_s": summary["duration_s"],
                                      "seconds": summary["seconds"], "cpu_seconds": summary["cpu_seconds"]})
        return visual, tactile

    # -- 2. models
    def train(self, visual: Dataset, tactile: Dataset) -> Trained:
        """Fit the four models on the descriptors, save them, and score them on the unlabelled tactile clouds."""
        from recognition.evaluate import cross_validate_features, evaluate_config, evaluate_features
        from recognition.model_io import save_model
        from recognition.pipeline import fit_recognizer, pipeline_entry

        s = self.settings
        configs = model_configs(s.dimension, s.step)
        X_source, y_source = visual.matrices()
        X_target, y_target = tactile.matrices()
        self._step(STEP_TRAINING, 0, 3)
        models: dict[str, Any] = {}
        directory = s.output / "models"
        directory.mkdir(parents=True, exist_ok=True)
        for name, config in configs.items():
            uses_target = pipeline_entry(config.type).uses_target
            recognizer = fit_recognizer(config, X_source[config.descriptor], y_source,
                                        X_target[config.descriptor] if uses_target else None)
            if name == PRIMARY_MODEL and s.stop_at is not None:
                recognizer.calibrate(self._partial_set(visual, config))
            models[name] = recognizer
            save_model(recognizer, directory / f"{name}.npz")
        self._step(STEP_TRAINING, 1, 3)
        # The paper-style table: the seed's CLUE without transfer (CMR) and with GFK (TL-CMR), every classifier,
        # and tl-cmr-plus with its bootstrap interval, scored on the unlabelled tactile clouds (their labels only score).
        seed_config = configs["tl-cmr"]
        clue = seed_config.descriptor
        table = evaluate_features({clue: X_source[clue]}, y_source, {clue: X_target[clue]}, y_target,
                                  transfers=("none", "gfk"), equalize=seed_config.equalize,
                                  transfer_params={"gfk": {"n_components": s.dimension}}, seed=s.seed)
        plus_config = configs["tl-cmr-plus"]
        plus = evaluate_config(plus_config, X_source[plus_config.descriptor], y_source, X_target[plus_config.descriptor],
                               y_target, seed=s.seed)
        # touch-bridge-gfk, the demo's answer: the visual clouds explored virtually on the live grid, a GFK fitted with
        # the unlabelled touches' features (their labels only score),
        # scored on the unlabelled touches described with their sessions' geometries.
        bridge_config = configs["touch-bridge-gfk"]
        bridge = evaluate_config(bridge_config, X_source[bridge_config.descriptor], y_source,
                                 X_target[bridge_config.descriptor], y_target, seed=s.seed)
        self._step(STEP_TRAINING, 2, 3)
        folds = min(s.cv_folds, min(len(v) for v in visual.clouds.values()))
        monomodal = cross_validate_features({clue: X_source[clue]}, y_source, folds=folds, equalize=seed_config.equalize,
                                            seed=s.seed)
        self._step(STEP_TRAINING, 3, 3)
        return Trained(models, table, plus, monomodal, bridge)

    @staticmethod
    def _partial_set(visual: Dataset, config: Any) -> Any:
        """The first presses of every visual cloud's virtual exploration, for the answer's anytime posterior.

        One prefix per strategy and cloud (``vtac train`` draws three): the demo's visual dataset is large
        enough, and its training stays within its time budget. Clouds in :meth:`Dataset.matrices` order.
        """
        from recognition.anytime import partial_descriptors
        from recognition.pipeline import pipeline_entry

        clouds = [c for label in visual.clouds for c in visual.clouds[label]]
        labels = [label for label in visual.clouds for _ in visual.clouds[label]]
        geometries = [g for label in visual.clouds for g in visual.geometries.get(label, [None] * len(visual.clouds[label]))]
        descriptor = pipeline_entry(config.type).make_descriptor(config, "source")
        return partial_descriptors(descriptor, clouds, labels, geometries, count=1)

    # -- 3. live sessions
    def live(self, models: Mapping[str, Any]) -> list[LiveResult]:
        """Explore the chosen objects at new poses and recognise them with every model.

        One object: explored in this process with the live view. Several (``--object all``):
        explored in the worker processes, with a progress bar over the objects.
        """
        from contextlib import nullcontext

        from drivers.sim.objects import builtin_object_names
        from exploration.grid import STRATEGY_ORDERS
        from exploration.session import run_session
        from vtac.app.cell import session_devices

        s = self.settings
        numbers = {n: i for i, n in enumerate(builtin_object_names())}
        anytime = None
        if s.stop_at is not None:
            anytime = (str(s.output / "models" / f"{PRIMARY_MODEL}.npz"), s.stop_at, s.min_presses, s.strategy)
        jobs = []
        for name in s.objects:
            pose = random_pose((s.seed, numbers[name], 99))
            seed = s.seed * 1000 + numbers[name] * 10 + 9
            jobs.append(_Job(STEP_LIVE, (name,), _explore_job,
                             (name, pose, seed, s.step, str(s.output / "sessions" / "live" / name), s.dimension, s.step,
                              anytime, str(cell_file(s)), s.arm)))
        summaries: dict[str, dict[str, Any]] = {}
        if len(jobs) == 1:
            name, pose, seed, step, directory, _, model_step = jobs[0].args[:7]
            self._step(f"live: exploring {name}", 0, 1)
            started = time.monotonic()
            order = STRATEGY_ORDERS[s.strategy] if s.stop_at is not None else "serpentine"
            config = session_config(name, pose, seed, step, order, cell_file(s), s.arm)
            rule = (s.stop_at, s.min_presses) if s.stop_at is not None else None
            runner = _anytime_runner(models[PRIMARY_MODEL], config, rule, self._on_posterior)
            with session_devices(config) as devices:
                view = self._live_view(devices.skin, config.press.beta) if self._live_view else nullcontext()
                with view as shown:
                    result = run_session(config, devices, directory, progress=getattr(shown, "update", None),
                                         anytime=runner)
            if result.abort is not None:
                raise ExplorationError(f"the live exploration of {name} aborted: {result.abort}")
            if len(result.cloud_points) == 0:
                raise ExplorationError(f"the live exploration of {name} gave no contact point")
            explored = time.monotonic()
            features = describe_clouds([result.cloud_points], "target", s.dimension, step=model_step,
                                       geometries=[result.geometry])
            summaries[name] = {**result.summary(), "cloud_points": result.cloud_points, "geometry": result.geometry,
                               "features": {key: value[0] for key, value in features.items()},
                               "posteriors": [p.to_dict() for p in result.posteriors], "completed": result.completed,
                               "seconds": {"arm + skin": explored - started, "descriptors": time.monotonic() - explored}}
            self._step(f"live: exploring {name}", 1, 1)
        else:
            jobs.sort(key=lambda job: -grid_vertices(job.args[0], job.args[1][2], s.step))
            self._step(STEP_LIVE, 0, len(jobs))
            for job, summary in _run_jobs(jobs, s.workers):
                summaries[job.key[0]] = summary
                self._step(STEP_LIVE, len(summaries), len(jobs))
        results = []
        for name in s.objects:
            summary = summaries[name]
            pose = random_pose((s.seed, numbers[name], 99))
            predictions = _predictions(models, summary["features"])
            posteriors = summary.get("posteriors") or []
            decided = next((p for p in posteriors if p.get("decided")), None)
            if decided is not None:
                # The answer is the anytime decision; every model recognised the same cloud, the presses made.
                label = "unknown" if decided["rejected"] else decided["label"]
                predictions[PRIMARY_MODEL] = {**predictions[PRIMARY_MODEL], "label": label,
                                              "confidence": decided["confidence"], "unknown": decided["unknown"]}
            results.append(LiveResult(name, pose, summary["cloud_points"], s.output / "sessions" / "live" / name,
                                      summary["vertices"], summary["duration_s"], summary["sim_duration_s"],
                                      predictions, summary["geometry"], summary.get("completed"), posteriors))
        return results

    def run(self) -> DemoResult:
        from vtac.app.cellcal import BackgroundCalibration
        from vtac.app.report import write_report

        timings: dict[str, float] = {}
        started = time.monotonic()
        # The cell is calibrated first, as a user calibrates a new cell (or loaded from an earlier run): its
        # commands mostly wait on the simulated devices, so they run beside the camera captures; every session
        # waits for the file.
        calibrating = BackgroundCalibration(
            cell_file(self.settings), places=self.settings.calibration_places, reuse=not self.settings.recalibrate
        )
        visual, tactile = self.gather()
        self.cell_calibration = calibrating.result()
        timings["visual dataset + unlabelled touches"] = time.monotonic() - started
        mark = time.monotonic()
        trained = self.train(visual, tactile)
        timings["training + accuracy tables"] = time.monotonic() - mark
        mark = time.monotonic()
        live = self.live(trained.models)
        timings["live sessions"] = time.monotonic() - mark
        result = DemoResult(self.settings, visual.clouds, tactile.clouds, live, trained.table, trained.monomodal,
                            plus=trained.plus, bridge=trained.bridge, timings=timings, work=self.work, cpu=self.cpu,
                            sessions=self.sessions, cell_calibration=self.cell_calibration)
        mark = time.monotonic()
        result.report = write_report(result)
        timings["report"] = time.monotonic() - mark
        timings["total"] = time.monotonic() - started
        write_report(result)  # again, with the report's own timing in it
        return result
