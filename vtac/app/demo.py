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

import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from drivers.sim.objects import builtin_object_names
from exploration.errors import ExplorationError
from exploration.grid import STRATEGY_ORDERS
from exploration.session import run_session
from recognition.anytime import partial_descriptors
from recognition.clouds import write_cloud
from recognition.evaluate import cross_validate_features, evaluate_config, evaluate_features
from recognition.geometry import write_geometry
from recognition.model_io import save_model
from recognition.pipeline import fit_recognizer, pipeline_entry
from vtac.app.cell import session_devices
from vtac.app.cellcal import BackgroundCalibration
from vtac.app.demo_jobs import (
    Job,
    anytime_runner,
    capture_job,
    cell_file,
    describe_clouds,
    explore_job,
    grid_vertices,
    model_configs,
    run_jobs,
    session_config,
)
from vtac.app.demo_types import (
    PRIMARY_MODEL,
    STEP_CAMERA,
    STEP_LIVE,
    STEP_TOUCHES,
    STEP_TRAINING,
    Dataset,
    DemoResult,
    DemoSettings,
    LiveResult,
    StepCallback,
    Trained,
    random_pose,
)
from vtac.app.report import write_figures, write_summary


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
        s = self.settings
        names = s.catalog_names()
        numbers = {n: i for i, n in enumerate(builtin_object_names())}
        cache = None if s.cache is None else str(s.cache)
        captures = [Job(STEP_CAMERA, (name,), capture_job,
                         (name, s.views, s.poses, s.seed, str(s.output / "visual"), s.dimension, cache, s.step))
                    for name in names]
        touches = []
        for name in names:
            number = numbers[name]
            for touch in range(s.touches):
                pose = random_pose((s.seed, number, touch, 1))
                directory = s.output / "sessions" / "training" / f"{name}-{touch}"
                touches.append(Job(STEP_TOUCHES, (name, touch), explore_job,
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
        for job, result in run_jobs([*captures, *touches], s.workers):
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


        s = self.settings
        numbers = {n: i for i, n in enumerate(builtin_object_names())}
        anytime = None
        if s.stop_at is not None:
            anytime = (str(s.output / "models" / f"{PRIMARY_MODEL}.npz"), s.stop_at, s.min_presses, s.strategy)
        jobs = []
        for name in s.objects:
            pose = random_pose((s.seed, numbers[name], 99))
            seed = s.seed * 1000 + numbers[name] * 10 + 9
            jobs.append(Job(STEP_LIVE, (name,), explore_job,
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
            runner = anytime_runner(models[PRIMARY_MODEL], config, rule, self._on_posterior)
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
            for job, summary in run_jobs(jobs, s.workers):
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
        images = write_figures(result)  # the figures once; the text files after them carry the report's timing
        timings["report"] = time.monotonic() - mark
        timings["total"] = time.monotonic() - started
        result.report = write_summary(result, images)
        return result

