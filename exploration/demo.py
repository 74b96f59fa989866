"""The end-to-end demonstration on the simulated devices (``vtac demo``).

It follows the seed's experiment (Falco et al. 2019, Sec. VI) on the embedded
simulated world, through the real drivers and protocols:

1. the simulated RGB-D camera captures the visual dataset of the 15 built-in
   objects (views over two placements each, clouds in the camera's frame);
2. the simulated arm and skin explore every object a few times, at random
   poses, giving unlabelled tactile clouds; the CMR model (visual clouds only)
   and the TL-CMR model (visual clouds + the unlabelled tactile ones) are trained;
3. the chosen object is put on the table at a new pose and explored once more as
   a live session; both models recognise its cloud;
4. a report (Markdown and HTML, PNG figures) is written.

Every step but the live sessions runs in ``workers`` processes. Labels of the
tactile clouds are used only to score, never to fit.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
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


@dataclass(frozen=True)
class DemoSettings:
    """What the demo does; :meth:`defaults` gives the full and the quick variant."""

    objects: tuple[str, ...]  # objects recognised live
    output: Path
    seed: int = 0
    views: int = 40  # visual clouds per object
    poses: int = 2  # placements of each object seen by the camera
    touches: int = 2  # unlabelled tactile explorations per object for the transfer
    step: float = 0.01  # exploration grid step, metres
    training_step: float = 0.01  # grid step of the unlabelled explorations, metres
    workers: int = 1
    cv_folds: int = 10
    catalog: tuple[str, ...] | None = None  # objects learnt (seen and touched); None: the 15 built-ins
    dimension: int = 27  # subspace dimension of the transfer (the seed's d)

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
    ) -> DemoSettings:
        workers = workers or max(1, os.cpu_count() or 1)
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
            )
        # The unlabelled touches use a 2 cm grid (a quarter of the presses of the seed's 1 cm); the live
        # session, the one recognised, uses the seed's 1 cm.
        return cls(tuple(objects), Path(output), seed, views=40, poses=2, touches=2, step=0.01, training_step=0.02,
                   workers=workers)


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


# ------------------------------------------------------------------------------- worker processes


def _capture_worker(name: str, views: int, poses: int, seed: int, directory: str) -> tuple[str, list[np.ndarray]]:
    from drivers.sim.camera import capture_object_views
    from recognition.clouds import write_cloud

    clouds = []
    for view in capture_object_views(name, views, poses, seed, "camera"):
        write_cloud(Path(directory) / name / f"{view.index:03d}.pcd", view.points)
        clouds.append(view.points)
    return name, clouds


def session_config(name: str, pose: tuple[float, float, float], seed: int, step: float) -> SessionConfig:
    return SessionConfig(seed=seed, object=ObjectConfig(name=name, pose=pose)).replace(grid__step=step)


def _explore_worker(name: str, pose: tuple[float, float, float], seed: int, step: float, directory: str) -> dict[str, Any]:
    from exploration.devices import simulated_devices
    from exploration.session import run_session

    config = session_config(name, pose, seed, step)
    with simulated_devices(name, pose, seed=seed) as devices:
        result = run_session(config, devices, directory)
    if result.abort is not None:
        raise ExplorationError(f"exploration of {name} aborted: {result.abort}")
    summary = result.summary()
    summary["cloud_points"] = result.cloud_points
    return summary


# ---------------------------------------------------------------------------------------- the demo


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


@dataclass
class DemoResult:
    settings: DemoSettings
    visual: dict[str, list[np.ndarray]]
    tactile: dict[str, list[np.ndarray]]
    live: list[LiveResult]
    table: Any  # recognition.evaluate.Evaluation on the unlabelled tactile clouds
    monomodal: Any  # recognition.evaluate.Evaluation, k-fold on the visual clouds
    timings: dict[str, float] = field(default_factory=dict)
    report: Path | None = None

    @property
    def live_accuracy(self) -> dict[str, float]:
        out = {}
        for model in ("cmr", "tl-cmr"):
            hits = [r.predictions[model]["label"] == r.truth for r in self.live]
            out[model] = float(np.mean(hits)) if hits else float("nan")
        return out


StepCallback = Callable[[str, int, int], None]  # (step description, done, total)


def _parallel(fn: Callable[..., Any], jobs: list[tuple[Any, ...]], workers: int, on_done: Callable[[], None]) -> Iterator[Any]:
    """Run ``fn(*job)`` for every job, ``workers`` processes at a time, yielding results in job order."""
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            result = fn(*job)
            on_done()
            yield result
        return
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
        futures = [pool.submit(fn, *job) for job in jobs]
        for future in futures:
            result = future.result()
            on_done()
            yield result


class Demo:
    """Runs the demonstration step by step; ``step`` reports progress, ``live_view`` wraps the live sessions.

    Parameters
    ----------
    settings
        What to do.
    step
        Called as ``step(description, done, total)`` while a step advances.
    live_view
        ``live_view(skin, beta)`` returns a context manager with an ``update(progress)``
        method (e.g. :class:`exploration.view.LiveView`), or None for no view.
    """

    def __init__(
        self, settings: DemoSettings, step: StepCallback | None = None, live_view: Callable[[Any, float], Any] | None = None
    ) -> None:
        self.settings = settings
        self._step = step or (lambda description, done, total: None)
        self._live_view = live_view

    # -- 1. visual dataset
    def capture(self) -> dict[str, list[np.ndarray]]:
        s = self.settings
        names = s.catalog_names()
        done = [0]

        def tick() -> None:
            done[0] += 1
            self._step("camera: visual dataset", done[0], len(names))

        self._step("camera: visual dataset", 0, len(names))
        jobs = [(name, s.views, s.poses, s.seed, str(s.output / "visual")) for name in names]
        return dict(_parallel(_capture_worker, jobs, s.workers, tick))

    # -- 2. unlabelled tactile clouds
    def explore_unlabelled(self) -> dict[str, list[np.ndarray]]:
        from drivers.sim.objects import builtin_object_names
        from recognition.clouds import write_cloud

        s = self.settings
        jobs = []
        numbers = {n: i for i, n in enumerate(builtin_object_names())}
        for name in s.catalog_names():
            number = numbers[name]
            for touch in range(s.touches):
                seed = s.seed * 1000 + number * 10 + touch
                directory = s.output / "sessions" / "training" / f"{name}-{touch}"
                jobs.append((name, random_pose((s.seed, number, touch, 1)), seed, s.training_step, str(directory)))
        done = [0]

        def tick() -> None:
            done[0] += 1
            self._step("arm + skin: unlabelled touches", done[0], len(jobs))

        self._step("arm + skin: unlabelled touches", 0, len(jobs))
        tactile: dict[str, list[np.ndarray]] = {}
        for job, summary in zip(jobs, _parallel(_explore_worker, jobs, s.workers, tick), strict=True):
            name = job[0]
            cloud = summary["cloud_points"]
            if len(cloud) == 0:
                raise ExplorationError(f"the exploration of {name} gave no contact point")
            write_cloud(s.output / "tactile" / name / f"{len(tactile.get(name, [])):03d}.pcd", cloud)
            tactile.setdefault(name, []).append(cloud)
        return tactile

    # -- 3. models
    def train(self, visual: dict[str, list[np.ndarray]], tactile: dict[str, list[np.ndarray]]) -> tuple[Any, Any, Any, Any]:
        from recognition.evaluate import cross_validate_features, evaluate_features
        from recognition.features import compute_descriptors
        from recognition.model_io import save_model
        from recognition.pipeline import fit_recognizer, make_config, make_config_descriptor, make_equalizer

        s = self.settings
        cmr_config = make_config("cmr")
        tl_config = make_config("tl-cmr", transfer_params={"n_components": s.dimension})
        if (cmr_config.descriptor, cmr_config.descriptor_params, cmr_config.equalize) != (
            tl_config.descriptor,
            tl_config.descriptor_params,
            tl_config.equalize,
        ):
            raise ConfigError("the demo's CMR and TL-CMR pipelines must share their descriptor")
        name = tl_config.descriptor
        descriptor, equalizer = make_config_descriptor(tl_config), make_equalizer(tl_config)
        source_clouds = [c for label in visual for c in visual[label]]
        y_source = [label for label in visual for _ in visual[label]]
        target_clouds = [c for label in tactile for c in tactile[label]]
        y_target = [label for label in tactile for _ in tactile[label]]
        total = len(source_clouds) + len(target_clouds)
        self._step("descriptors", 0, total)
        X_source = compute_descriptors(source_clouds, {name: descriptor}, equalizer, workers=s.workers)[name]
        self._step("descriptors", len(source_clouds), total)
        X_target = compute_descriptors(target_clouds, {name: descriptor}, equalizer, workers=s.workers)[name]
        self._step("descriptors", total, total)
        self._step("training", 0, 2)
        cmr = fit_recognizer(cmr_config, X_source, y_source)
        tl_cmr = fit_recognizer(tl_config, X_source, y_source, X_target)
        models = s.output / "models"
        models.mkdir(parents=True, exist_ok=True)
        save_model(cmr, models / "cmr.npz")
        save_model(tl_cmr, models / "tl-cmr.npz")
        self._step("training", 1, 2)
        # The paper-style table: CLUE without transfer (CMR) and with GFK (TL-CMR), every classifier,
        # scored on the unlabelled tactile clouds (their labels only score).
        table = evaluate_features(
            {name: X_source},
            y_source,
            {name: X_target},
            y_target,
            transfers=("none", "gfk"),
            equalize=tl_config.equalize,
            transfer_params={"gfk": {"n_components": s.dimension}},
        )
        folds = min(s.cv_folds, min(len(v) for v in visual.values()))
        monomodal = cross_validate_features({name: X_source}, y_source, folds=folds, equalize=tl_config.equalize)
        self._step("training", 2, 2)
        return cmr, tl_cmr, table, monomodal

    # -- 4. live sessions
    def live(self, cmr: Any, tl_cmr: Any) -> list[LiveResult]:
        """Explore the chosen objects at new poses and recognise them with both models.

        One object: explored in this process with the live view. Several (``--object all``):
        explored in the worker processes, with a progress bar over the objects.
        """
        from contextlib import nullcontext

        from drivers.sim.objects import builtin_object_names
        from exploration.devices import simulated_devices
        from exploration.session import run_session

        s = self.settings
        numbers = {n: i for i, n in enumerate(builtin_object_names())}
        jobs = []
        for name in s.objects:
            pose = random_pose((s.seed, numbers[name], 99))
            seed = s.seed * 1000 + numbers[name] * 10 + 9
            jobs.append((name, pose, seed, s.step, str(s.output / "sessions" / "live" / name)))
        summaries: list[dict[str, Any]] = []
        if len(jobs) == 1:
            name, pose, seed, step, directory = jobs[0]
            self._step(f"live: exploring {name}", 0, 1)
            config = session_config(name, pose, seed, step)
            with simulated_devices(name, pose, seed=seed) as devices:
                view = self._live_view(devices.skin, config.press.beta) if self._live_view else nullcontext()
                with view as shown:
                    result = run_session(config, devices, directory, progress=getattr(shown, "update", None))
            if result.abort is not None:
                raise ExplorationError(f"the live exploration of {name} aborted: {result.abort}")
            summaries.append({**result.summary(), "cloud_points": result.cloud_points})
            self._step(f"live: exploring {name}", 1, 1)
        else:
            done = [0]

            def tick() -> None:
                done[0] += 1
                self._step("live sessions", done[0], len(jobs))

            self._step("live sessions", 0, len(jobs))
            summaries = list(_parallel(_explore_worker, jobs, s.workers, tick))
        results = []
        for (name, pose, _, _, directory), summary in zip(jobs, summaries, strict=True):
            cloud = summary["cloud_points"]
            predictions = {}
            for model_name, model in (("cmr", cmr), ("tl-cmr", tl_cmr)):
                p = model.predict([cloud])
                label = p.labels[0]
                scores = dict(zip(p.classes, (float(v) for v in p.scores[0]), strict=True))
                predictions[model_name] = {"label": label, "score": scores[label], "scores": scores}
            results.append(LiveResult(name, pose, cloud, Path(directory), summary["vertices"], summary["duration_s"],
                                      summary["sim_duration_s"], predictions))
        return results

    def run(self) -> DemoResult:
        from exploration.report import write_report

        timings: dict[str, float] = {}
        started = time.monotonic()
        visual = self.capture()
        timings["capture"] = time.monotonic() - started
        mark = time.monotonic()
        tactile = self.explore_unlabelled()
        timings["unlabelled explorations"] = time.monotonic() - mark
        mark = time.monotonic()
        cmr, tl_cmr, table, monomodal = self.train(visual, tactile)
        timings["descriptors and training"] = time.monotonic() - mark
        mark = time.monotonic()
        live = self.live(cmr, tl_cmr)
        timings["live sessions"] = time.monotonic() - mark
        result = DemoResult(self.settings, visual, tactile, live, table, monomodal, timings)
        mark = time.monotonic()
        result.report = write_report(result)
        timings["report"] = time.monotonic() - mark
        timings["total"] = time.monotonic() - started
        write_report(result)  # again, with the report's own timing in it
        return result
