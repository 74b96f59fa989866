"""Scale: featurizing a procedural library on a local Dask cluster, and training on libraries of 1k-10k clouds.

    .venv/bin/python bench/scale.py [--library DIR] [--classes 500] [--views 4] [--sizes 1000 5000 10000]
                                    [--stages featurize cpu train accuracy] [--quick]

Stages (all by default):

``featurize``
    the library (``bench/_library.py``: procedural objects of the simulator's primitives,
    ``--classes`` x ``--views`` camera views, rendered once into ``--library`` and reused)
    featurized by ``recognition.featurize`` on a ``distributed.LocalCluster`` of 1 then 2 worker
    processes (one thread each), and, as the same-run reference, on the local process pool of 1
    then 2 processes. Figures: clouds/s per worker, the 2-vs-1 scaling ratio. Each run is timed
    after a warm-up batch (worker start-up and imports excluded).
``cpu``
    CPU (``time.process_time``) of the default pipeline's source descriptor (``touch-shape``,
    camera role) per camera cloud of 4,096 points (close views of large objects, seeded subsets),
    and of the seed's equalization (MLS + voxel grid) before it.
``train``
    train (``fit_recognizer``) plus predict time and the peak resident memory of a child process
    per library size, default pipeline (touch-bridge-gfk), the classifier chosen by size
    (``recognition.classifiers.for_library_size``: nystroem at 500 classes), 500 classes.
    **Features past the rendered views are replicas**: a library of N clouds holds the
    ``--views`` real descriptors of each class and, beyond them, copies of those with every value
    multiplied by (1 + 0.03 z), z standard normal (seeded). ``--predict`` further replicas (two
    per class by default) are the unlabelled target rows of the GFK and the clouds predicted. The
    fitted growth is the least-squares slope of log(time) and log(memory) against log(N).
``accuracy``
    the approximate classifiers against the exact ones on the real descriptors (touch-bridge, no
    transfer): trained on views 0 .. V-2 of each object, tested on view V-1 (a visual-to-visual
    split, not cross-modal), at 100 classes and at all of the library's.

Timings depend on the machine's load (printed); the scaling ratio is only meaningful with two
idle cores.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
# Run as a script, this directory comes first on sys.path, and bench/recognition.py would shadow the package.
if sys.path and Path(sys.path[0]).resolve() == HERE:
    sys.path.pop(0)
sys.path.insert(0, str(HERE.parent))
sys.path.append(str(HERE))

from _figures import figure  # noqa: E402
from _library import build_library  # noqa: E402

BENCH = "scale"
JITTER = 0.03  # relative, per value, of the replicated descriptors


def _load() -> str:
    return f"load average {os.getloadavg()[0]:.2f}"


# -- featurize --------------------------------------------------------------------------------------


def _timed_featurize(library: Path, executor, workers: int, batch: int) -> tuple[float, int]:  # noqa: ANN001
    from recognition.featurize import featurize_dataset, make_featurizer

    featurizer = make_featurizer("touch-bridge-gfk", "source")
    with tempfile.TemporaryDirectory() as tmp:
        warm = Path(tmp) / "warm"
        # a warm-up on a copy of the first objects: the workers import, open3d and numpy warm up, excluded from the timing
        for label_dir in sorted(library.iterdir())[: 2 * workers]:
            shutil.copytree(label_dir, warm / label_dir.name)
        featurize_dataset(warm, Path(tmp) / "warm.store", featurizer, executor=executor, workers=workers, batch_size=2)
        start = time.perf_counter()
        report = featurize_dataset(library, Path(tmp) / "store", featurizer, executor=executor, workers=workers,
                                   batch_size=batch)
        return time.perf_counter() - start, report.written


def _subset(library: Path, classes: int | None, into: Path) -> Path:
    """The first ``classes`` objects of the library (symbolic links in ``into``), or the whole library."""
    if classes is None:
        return library
    into.mkdir(parents=True, exist_ok=True)
    for label_dir in sorted(library.iterdir())[:classes]:
        (into / label_dir.name).symlink_to(label_dir.resolve(), target_is_directory=True)
    return into


def stage_featurize(library: Path, batch: int) -> None:
    from distributed import Client, LocalCluster

    from recognition.features import local_executor

    rates: dict[str, dict[int, float]] = {"dask": {}, "local pool": {}}
    for workers in (1, 2):
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                          silence_logs=40) as cluster, Client(cluster) as client:
            with client.get_executor(pure=False) as executor:
                elapsed, n = _timed_featurize(library, executor, workers, batch)
        rates["dask"][workers] = n / elapsed
        print(f"dask, {workers} worker(s): {n} clouds in {elapsed:.1f} s, {n / elapsed / workers:.1f} clouds/s per worker "
              f"({_load()})", flush=True)
        with local_executor(workers) as pool:
            elapsed, n = _timed_featurize(library, pool, workers, batch)
        rates["local pool"][workers] = n / elapsed
        print(f"local pool, {workers} process(es): {n} clouds in {elapsed:.1f} s, {n / elapsed / workers:.1f} clouds/s "
              f"per process ({_load()})", flush=True)
    for engine, rate in rates.items():
        figure(BENCH, f"featurize throughput per worker, {engine}, 1 worker", rate[1], "clouds/s")
        figure(BENCH, f"featurize throughput per worker, {engine}, 2 workers", rate[2] / 2, "clouds/s")
    figure(BENCH, "featurize scaling 1 -> 2 Dask workers (throughput ratio)", rates["dask"][2] / rates["dask"][1], "x",
           target=">= 1.8", reference=rates["local pool"][2] / rates["local pool"][1], reference_name="local pool 1 -> 2")


# -- cpu --------------------------------------------------------------------------------------------


def stage_cpu(n_clouds: int = 12, points: int = 4096) -> None:
    from drivers.sim.camera import ViewRig, capture_object_views
    from recognition.equalize import Equalizer
    from recognition.geometry import CloudGeometry
    from recognition.pipeline import make_config, pipeline_entry

    rig = ViewRig(distance=(0.3, 0.4), elevation_deg=(60.0, 85.0))  # close and from above: 4k points and more
    clouds = []
    for label in ("shapes-a/large_plate", "shapes-b/large_disk", "mat", "shapes-a/wedge", "shapes-a/big_ring", "ruler"):
        for view in capture_object_views(label, n_views=4, n_poses=1, seed=5, rig=rig):
            if len(view.points) >= points and len(clouds) < n_clouds:
                subset = np.sort(np.random.default_rng(len(clouds)).choice(len(view.points), points, replace=False))
                geometry = CloudGeometry.of_camera_view(view.frame, view.table_normal, view.table_offset, np.eye(4))
                clouds.append((view.points[subset], geometry))
    config = make_config("touch-bridge-gfk")
    descriptor = pipeline_entry(config.type).make_descriptor(config, "source")
    equalizer = Equalizer()
    descriptor.compute(*clouds[0])  # first-call imports out of the timing
    equalizer.transform([clouds[0][0]])
    plain, equalized = [], []
    for cloud, geometry in clouds:
        start = time.process_time()
        descriptor.compute(cloud, geometry)
        plain.append(time.process_time() - start)
        start = time.process_time()
        descriptor.compute(equalizer.transform([cloud])[0], geometry)
        equalized.append(time.process_time() - start)
    print(f"{len(clouds)} camera clouds of {points} points: touch-shape {1000 * np.median(plain):.1f} ms median "
          f"({1000 * min(plain):.1f}-{1000 * max(plain):.1f}), equalization + touch-shape {1000 * np.median(equalized):.1f} ms "
          f"({1000 * min(equalized):.1f}-{1000 * max(equalized):.1f}) ({_load()})", flush=True)
    figure(BENCH, "CPU per 4k-point camera cloud, default descriptor (touch-shape, no equalization)",
           1000 * float(np.median(plain)), "ms", target="< 100")
    figure(BENCH, "CPU per 4k-point camera cloud, equalization + touch-shape", 1000 * float(np.median(equalized)), "ms",
           target="< 100", reference=1000 * float(np.median(plain)), reference_name="touch-shape alone")


# -- train ------------------------------------------------------------------------------------------


def library_features(library: Path, workers: int = 2):  # -> recognition.store.Features
    """The real descriptors of the library, featurized (resumably) into ``<library>.store``."""
    from recognition.featurize import featurize_dataset, make_featurizer
    from recognition.store import read_features

    store = library.with_name(library.name + ".store")
    featurize_dataset(library, store, make_featurizer("touch-bridge-gfk", "source"), workers=workers)
    return read_features(store)


def replicated(
    X: np.ndarray, labels: np.ndarray, per_class: int, seed: int, *, keep_real: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """``per_class`` rows of every class: its real rows first (unless not ``keep_real``), then jittered copies of them."""
    rng = np.random.default_rng(seed)
    rows, names = [], []
    for label in np.unique(labels):
        real = X[labels == label]
        take = real[np.arange(per_class) % len(real)]
        jitter = np.ones_like(take)
        extra = np.arange(per_class) >= (len(real) if keep_real else 0)
        jitter[extra] = 1.0 + JITTER * rng.normal(size=(int(extra.sum()), X.shape[1]))
        rows.append(take * jitter)
        names += [label] * per_class
    return np.vstack(rows), np.asarray(names)


def child_train(library: Path, size: int, classes: int, predict: int, classifier: str | None) -> None:
    """In a child process: fit and predict once, print the timings as JSON (the parent reads the peak memory)."""
    from recognition.pipeline import fit_recognizer, make_config, pipeline_entry
    from recognition.store_training import sized_classifier

    features = library_features(library)
    labels = np.asarray(features.labels)
    keep = np.isin(labels, np.unique(labels)[:classes])
    X, y = replicated(features.X[keep], labels[keep], size // classes, seed=1)
    X_target, _ = replicated(features.X[keep], labels[keep], max(1, predict // classes), seed=2, keep_real=False)
    config = make_config("touch-bridge-gfk")
    config = pipeline_entry(config.type).adapt(config, [None] * len(X_target))
    if classifier is None:
        config, _ = sized_classifier(config, len(y), classes)
    else:
        config = config.replace(classifier=classifier)
    start = time.perf_counter()
    recognizer = fit_recognizer(config, X, y, X_target)
    fitted = time.perf_counter() - start
    start = time.perf_counter()
    recognizer.predict_features(X_target)
    predicted = time.perf_counter() - start
    print(json.dumps({"fit": fitted, "predict": predicted, "classifier": config.classifier, "n": len(y),
                      "n_predict": len(X_target)}))


def _run_child(args: list[str]) -> tuple[dict, float]:
    """(the child's JSON, its peak resident memory in MB)."""
    with tempfile.TemporaryFile("w+") as out:
        env = dict(os.environ, PYTHONPATH=str(HERE.parent))
        child = subprocess.Popen([sys.executable, __file__, *args], stdout=out, env=env)
        _, status, usage = os.wait4(child.pid, 0)
        out.seek(0)
        text = out.read()
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"child {' '.join(args)} failed: {text[-500:]}")
    return json.loads(text.strip().splitlines()[-1]), usage.ru_maxrss / 1024  # Linux: kilobytes


def stage_train(library: Path, sizes: list[int], classes: int, predict: int, exact_up_to: int) -> None:
    library_features(library)  # featurized once here, not timed in the children
    results = []
    for size in sizes:
        measured, peak = _run_child(["--child-train", str(library), str(size), str(classes), str(predict), "auto"])
        total = measured["fit"] + measured["predict"]
        results.append((size, total, peak))
        print(f"{size} clouds, {classes} classes ({measured['classifier']}): train {measured['fit']:.1f} s + predict "
              f"{measured['n_predict']} {measured['predict']:.1f} s, peak {peak:.0f} MB ({_load()})", flush=True)
        reference = None
        if size <= exact_up_to:
            exact, exact_peak = _run_child(["--child-train", str(library), str(size), str(classes), str(predict), "svm-rbf"])
            reference = exact["fit"] + exact["predict"]
            print(f"  exact svm-rbf at {size}: train {exact['fit']:.1f} s + predict {exact['predict']:.1f} s, "
                  f"peak {exact_peak:.0f} MB", flush=True)
        figure(BENCH, f"train + predict, {size} clouds of {classes} classes ({measured['classifier']})", total, "s",
               target="< 120" if size >= 10_000 else "", reference=reference,
               reference_name="svm-rbf (exact)" if reference else "")
        figure(BENCH, f"peak memory, train + predict {size} clouds", peak, "MB", target="< 2048" if size >= 10_000 else "")
    if len(results) >= 2:
        n, t, m = (np.log([r[i] for r in results]) for i in range(3))
        time_slope, memory_slope = np.polyfit(n, t, 1)[0], np.polyfit(n, m, 1)[0]
        print(f"fitted growth: time ~ N^{time_slope:.2f}, peak memory ~ N^{memory_slope:.2f}", flush=True)
        figure(BENCH, "train + predict time growth exponent (time ~ N^b)", time_slope, "b")
        figure(BENCH, "peak memory growth exponent (memory ~ N^b)", memory_slope, "b")


# -- accuracy ---------------------------------------------------------------------------------------


def stage_accuracy(library: Path, class_counts: list[int]) -> None:
    from recognition.composition import build_transfer_classifier
    from recognition.pipeline import make_config
    from recognition.transfer._base import single_threaded_blas

    features = library_features(library)
    labels = np.asarray(features.labels)
    view = np.asarray([int(Path(p).stem) for p in features.paths])
    last = int(view.max())
    for classes in class_counts:
        keep = np.isin(labels, np.unique(labels)[:classes])
        train, test = keep & (view < last), keep & (view == last)
        for exact, approximate in (("svm-rbf", "nystroem"), ("1nn", "ann-1nn"), ("5nn", "ann-5nn")):
            scores = {}
            for name in (exact, approximate):
                model = build_transfer_classifier(make_config("touch-bridge", classifier=name))
                start = time.perf_counter()
                with single_threaded_blas():  # as fit_recognizer and Recognizer.predict_features run them
                    model.fit(features.X[train], labels[train])
                    predicted = model.predict(features.X[test])
                scores[name] = (float(np.mean(predicted == labels[test])), time.perf_counter() - start)
            print(f"{classes} classes, {int(train.sum())} train / {int(test.sum())} test views: {exact} "
                  f"{100 * scores[exact][0]:.1f} % ({scores[exact][1]:.2f} s), "
                  f"{approximate} {100 * scores[approximate][0]:.1f} % ({scores[approximate][1]:.2f} s)", flush=True)
            figure(BENCH, f"accuracy {approximate} vs {exact}, {classes} classes", 100 * scores[approximate][0], "%",
                   reference=100 * scores[exact][0], reference_name=exact)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--child-train"]:
        library, size, classes, predict, classifier = argv[1:6]
        child_train(Path(library), int(size), int(classes), int(predict), None if classifier == "auto" else classifier)
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--library", type=Path, default=None,
                        help="library directory (rendered there if missing; default: a temp dir)")
    parser.add_argument("--classes", type=int, default=500)
    parser.add_argument("--views", type=int, default=4)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 5000, 10000])
    parser.add_argument("--predict", type=int, default=1000, help="clouds predicted (and GFK target rows) per size")
    parser.add_argument("--exact-up-to", type=int, default=1000, help="also time the exact svm-rbf up to this size")
    parser.add_argument("--batch", type=int, default=16, help="clouds per featurize task")
    parser.add_argument("--featurize-classes", type=int, default=None, metavar="K",
                        help="featurize stage on the first K objects only (default: the whole library)")
    parser.add_argument("--stages", nargs="+", default=["featurize", "cpu", "train", "accuracy"],
                        choices=["featurize", "cpu", "train", "accuracy"])
    parser.add_argument("--jobs", type=int, default=2, help="processes rendering the library")
    parser.add_argument("--quick", action="store_true", help="40 classes x 3 views, sizes 400 and 800")
    args = parser.parse_args(argv)
    if args.quick:
        args.classes, args.views, args.sizes, args.predict, args.exact_up_to = 40, 3, [400, 800], 80, 800
    with tempfile.TemporaryDirectory() as tmp:
        library = args.library or Path(tmp) / "library"
        start = time.perf_counter()
        made = build_library(library, args.classes, args.views, jobs=args.jobs)
        if made:
            print(f"rendered {made} clouds in {time.perf_counter() - start:.0f} s", flush=True)
        if "featurize" in args.stages:
            stage_featurize(_subset(library, args.featurize_classes, Path(tmp) / "subset"), args.batch)
        if "cpu" in args.stages:
            stage_cpu()
        if "train" in args.stages:
            stage_train(library, args.sizes, args.classes, args.predict, args.exact_up_to)
        if "accuracy" in args.stages:
            stage_accuracy(library, sorted({min(100, args.classes), args.classes}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
