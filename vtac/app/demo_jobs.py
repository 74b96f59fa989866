"""The demo's jobs, run in its worker processes: the camera's captures and the explorations, each describing
the clouds it made (one equalization per cloud, the touch-shape descriptor with the cloud's geometry), the
models' configurations, and the pool that runs them longest first."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivers.sim.camera import capture_object_views
from drivers.sim.catalog import builtin_object
from exploration.anytime import AnytimeRecognizer, StopRule
from exploration.config import ObjectConfig, SessionConfig
from exploration.errors import ConfigError, ExplorationError
from exploration.grid import STRATEGY_ORDERS
from exploration.session import run_session
from exploration.sessiondir import cloud_geometry
from exploration.table import TableFit
from recognition.bridge import GFK_DIMENSION
from recognition.cache import DescriptorCache
from recognition.clouds import write_cloud
from recognition.features import compute_descriptors
from recognition.geometry import CloudGeometry, write_geometry
from recognition.improved import plus_config
from recognition.model_io import load_model
from recognition.pipeline import make_config, make_equalizer, pipeline_entry
from vtac.app.cell import session_devices
from vtac.app.cellcal import FAILED_NAME, SUMMARY_NAME
from vtac.app.demo_types import DemoSettings

# ------------------------------------------------------------------------------------ the models


def live_cell_geometry(step: float) -> Any:
    """What a live session of the demo will know of its cloud's cell (:func:`exploration.sessiondir.cloud_geometry`):
    the skin at the session's contact threshold, the grid ``step``, the press policy; no table plane yet."""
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
    config = make_config(
        "touch-bridge-gfk", descriptor_params={"grid_step": float(step)},
        transfer_params={"n_components": min(GFK_DIMENSION, dimension or GFK_DIMENSION)},
    )
    return pipeline_entry(config.type).adapt(config, [live_cell_geometry(step)])


def model_configs(dimension: int = 27, step: float = 0.01) -> dict[str, Any]:
    """The demo's pipeline configurations by model name (:data:`MODELS`), GFK with subspace dimension ``dimension``,
    touch-bridge on the live sessions' grid ``step`` (m)."""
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
    pose = np.eye(4) if view.frame == "camera" else view.T_base_camera
    return CloudGeometry.of_camera_view(view.frame, view.table_normal, view.table_offset, pose)


# ------------------------------------------------------------------------------- worker processes


def cpu_seconds() -> float:
    """CPU time of this process (all its threads) and of its finished children (the simulated devices' processes), seconds."""
    import resource

    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def capture_job(
    name: str, views: int, poses: int, seed: int, directory: str, dimension: int, cache: str | None, model_step: float
) -> dict[str, Any]:
    """Capture one object's visual clouds, write them with their geometry sidecars (as ``vtac capture`` does),
    describe them as source clouds (touch-bridge's on the grid ``model_step``)."""
    started, cpu_started = time.monotonic(), cpu_seconds()
    clouds, geometries = [], []
    for view in capture_object_views(name, views, poses, seed, "camera"):
        path = Path(directory) / name / f"{view.index:03d}.pcd"
        geometry = view_geometry(view)
        write_cloud(path, view.points)
        write_geometry(path, geometry)
        clouds.append(view.points)
        geometries.append(geometry)
    captured, cpu_captured = time.monotonic(), cpu_seconds()
    features = describe_clouds(clouds, "source", dimension, cache, step=model_step, geometries=geometries)
    return {"name": name, "clouds": clouds, "geometries": geometries, "features": features,
            "seconds": {"camera": captured - started, "descriptors": time.monotonic() - captured},
            "cpu_seconds": {"camera": cpu_captured - cpu_started, "descriptors": cpu_seconds() - cpu_captured}}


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


def optional_path(value: str | None) -> Path | None:
    return None if value is None else Path(value)


def explore_job(
    name: str, pose: tuple[float, float, float], seed: int, step: float, directory: str, dimension: int,
    model_step: float, anytime: tuple[str, float, int, str] | None = None, cell: str | None = None, arm: str = "auto",
) -> dict[str, Any]:
    """Explore one object (simulated arm and skin through the real drivers) on a ``step`` grid, describe the cloud as a
    target cloud with its session's geometry (touch-bridge's descriptor as the models of ``model_step`` take it).

    ``anytime`` (model file, stop probability, minimum presses, strategy): a live session recognised as it goes,
    stopped by the rule (``exploration.anytime``)."""
    if cell is not None:
        wait_for_cell(Path(cell))
    started, cpu_started = time.monotonic(), cpu_seconds()
    recognizer = None
    if anytime is not None:
        recognizer = load_model(anytime[0])
        config = session_config(name, pose, seed, step, STRATEGY_ORDERS[anytime[3]], optional_path(cell), arm)
    else:
        config = session_config(name, pose, seed, step, cell=optional_path(cell), arm=arm)
    runner = anytime_runner(recognizer, config, anytime[1:3] if anytime else None)
    with session_devices(config) as devices:
        result = run_session(config, devices, directory, anytime=runner)
    if result.abort is not None:
        raise ExplorationError(f"exploration of {name} aborted: {result.abort}")
    if len(result.cloud_points) == 0:
        raise ExplorationError(f"the exploration of {name} gave no contact point")
    explored, cpu_explored = time.monotonic(), cpu_seconds()
    features = describe_clouds([result.cloud_points], "target", dimension, step=model_step, geometries=[result.geometry])
    return {**result.summary(), "name": name, "cloud_points": result.cloud_points, "geometry": result.geometry,
            "features": {key: value[0] for key, value in features.items()},
            "posteriors": [p.to_dict() for p in result.posteriors], "completed": result.completed,
            "seconds": {"arm + skin": explored - started, "descriptors": time.monotonic() - explored},
            "cpu_seconds": {"arm + skin": cpu_explored - cpu_started, "descriptors": cpu_seconds() - cpu_explored}}


def anytime_runner(recognizer: Any, config: SessionConfig, rule: tuple[float, int] | None,
                    on_update: Callable[[Any], None] | None = None) -> Any:
    """The anytime recognizer of a live session (None without a model or a rule)."""
    if recognizer is None or rule is None:
        return None

    return AnytimeRecognizer(recognizer, config, StopRule(rule[0], rule[1]), on_update=on_update)


def grid_vertices(name: str, yaw: float, step: float) -> int:
    """About how many vertices a session plans over an object at ``yaw`` (its rotated box / step): its cost, for ordering."""
    low, high = (np.asarray(v, dtype=float) for v in builtin_object(name).bounds)
    length, width = (high - low)[:2]
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    return int((math.floor((length * c + width * s) / step) + 1) * (math.floor((length * s + width * c) / step) + 1))


@dataclass(frozen=True)
class Job:
    step: str  # the progress step it counts for
    key: tuple[Any, ...]
    function: Callable[..., dict[str, Any]]
    args: tuple[Any, ...]


def single_threaded_worker() -> None:
    """Pool initializer: one BLAS/OpenMP thread per process, for the libraries loaded now and the ones loaded later.

    The jobs already fill every core, one process each; a second BLAS thread per process only spins. Measured
    on the camera's views (a (307200, 3) x (3, 3) product per frame): 0.20 CPU-s per view with OpenBLAS's two
    threads, 0.084 with one.
    """
    from threadpoolctl import threadpool_limits

    for variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[variable] = "1"
    threadpool_limits(limits=1)


def run_jobs(jobs: Sequence[Job], workers: int) -> Iterator[tuple[Job, dict[str, Any]]]:
    """Run the jobs in the given order, ``workers`` processes at a time (``workers`` = 1: in this process, one after
    the other); yield ``(job, result)`` as each finishes."""
    if workers <= 1 or len(jobs) <= 1:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            for job in jobs:
                yield job, job.function(*job.args)
        return
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), initializer=single_threaded_worker) as pool:
        pending: dict[Future[dict[str, Any]], Job] = {pool.submit(job.function, *job.args): job for job in jobs}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield pending.pop(future), future.result()
        except BaseException:
            for future in pending:
                future.cancel()
            raise
