"""Recognition speed (and, with --table, accuracy) on a 600 visual + 75 tactile benchmark.

Run by hand, not in the test suite::

    .venv/bin/python bench/recognition.py                 # synthetic objects, speed only
    .venv/bin/python bench/recognition.py --table         # + the full accuracy tables, equalization on/off
    .venv/bin/python bench/recognition.py --sim --table   # objects of the simulated world (slow to generate)

Measured:

1. ``vtac evaluate`` of one pipeline (descriptor + GFK + RBF SVM) on 600 visual
   and 75 tactile clouds with a cold descriptor cache (target: < 60 s on the
   2-core machine), and again with a warm cache (the ratio is what the cache saves).
2. Classifying the 75 tactile descriptors with the trained model (target:
   < 20 ms), against a plain scikit-learn RBF SVC on the raw descriptors
   measured in the same run.

Datasets. ``synthetic``: 15 objects of extruded footprints (boxes, discs, L
shapes, rings); visual = a dense noisy view of the top and the walls facing
the camera (~3000 points), tactile = skin-module positions (8.3 mm pitch) on
the top surface. ``--sim``: the simulated world's 15 built-in objects; visual
= segmented views of the simulated PrimeSense camera (40 per object), tactile
= the union over presses at the vertices of a 1 cm grid of the skin-module
positions whose surface lies within 4 mm (pad travel) of the highest point
under the skin (a height-raster stand-in for a full exploration session: no
force model, no 0.8 N threshold).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

# This script is named like the package it measures: keep its own folder off the import path. Its descriptor
# workers (forkserver) re-run it as their main module with that path, so _figures is imported from its folder
# explicitly rather than through the path the first run had.
_HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(_HERE))
from _figures import figure  # noqa: E402

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

PITCH = 0.05 / 6  # skin module pitch (m)
GRID_STEP = 0.01  # exploration grid step (m), the seed's 1 cm
COMPLIANCE = 0.004  # pad travel (m): modules this far below the first contact still touch


# -- synthetic objects -----------------------------------------------------------------------------------------

Footprint = Callable[[np.ndarray], np.ndarray]


def rect(w: float, d: float) -> Footprint:
    return lambda xy: (np.abs(xy[:, 0]) <= w / 2) & (np.abs(xy[:, 1]) <= d / 2)


def disk(r: float) -> Footprint:
    return lambda xy: np.hypot(xy[:, 0], xy[:, 1]) <= r


def ring(r_out: float, r_in: float) -> Footprint:
    return lambda xy: (np.hypot(xy[:, 0], xy[:, 1]) <= r_out) & (np.hypot(xy[:, 0], xy[:, 1]) >= r_in)


def ell(a: float, t: float) -> Footprint:
    def inside(xy: np.ndarray) -> np.ndarray:
        x, y = xy[:, 0] + a / 2, xy[:, 1] + a / 2
        return (x >= 0) & (x <= a) & (y >= 0) & (y <= a) & ((x <= t) | (y <= t))

    return inside


#: name -> (footprint, bounding half-extent (m), height (m))
SYNTHETIC: dict[str, tuple[Footprint, float, float]] = {
    "cube": (rect(0.05, 0.05), 0.025, 0.05),
    "tall-box": (rect(0.04, 0.04), 0.02, 0.10),
    "brick": (rect(0.10, 0.05), 0.05, 0.03),
    "plate": (rect(0.12, 0.08), 0.06, 0.012),
    "bar": (rect(0.14, 0.02), 0.07, 0.02),
    "can": (disk(0.033), 0.033, 0.11),
    "puck": (disk(0.04), 0.04, 0.025),
    "coin": (disk(0.02), 0.02, 0.006),
    "column": (disk(0.015), 0.015, 0.09),
    "ell": (ell(0.09, 0.03), 0.045, 0.03),
    "ell-thin": (ell(0.07, 0.015), 0.035, 0.01),
    "ell-tall": (ell(0.06, 0.025), 0.03, 0.07),
    "tape": (ring(0.045, 0.03), 0.045, 0.025),
    "washer": (ring(0.03, 0.012), 0.03, 0.005),
    "pipe": (ring(0.025, 0.02), 0.025, 0.08),
}


def _rotate_z(points: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return points @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T


def synthetic_visual(name: str, rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    inside, half, height = SYNTHETIC[name]
    candidates = rng.uniform(-half, half, size=(30 * n, 2))
    footprint = candidates[inside(candidates)]
    top = np.column_stack([footprint[: n // 2], np.full(min(n // 2, len(footprint)), height)])
    edge = footprint[~inside(footprint + [0.003, 0.0]) | ~inside(footprint + [0.0, 0.003])][: n // 2]
    walls = np.column_stack([edge, rng.uniform(0.0, height, len(edge))])
    cloud = np.vstack([top, walls])
    cloud = _rotate_z(cloud, rng.uniform(0, 2 * np.pi))
    # depth noise along the (tilted) viewing ray, about 1.5 mm at 0.7 m
    view = np.array([0.5, 0.0, -0.85]) / np.linalg.norm([0.5, 0.0, -0.85])
    cloud = cloud + rng.normal(scale=0.0015, size=(len(cloud), 1)) * view + rng.normal(scale=0.0005, size=cloud.shape)
    return cloud + [0.55, 0.0, 0.0]


def synthetic_tactile(name: str, rng: np.random.Generator) -> np.ndarray:
    inside, half, height = SYNTHETIC[name]
    axis = np.arange(-half - PITCH, half + PITCH, PITCH)
    grid = np.stack(np.meshgrid(axis, axis), axis=-1).reshape(-1, 2) + rng.uniform(0, PITCH, 2)
    grid = _rotate_z(np.column_stack([grid, np.zeros(len(grid))]), rng.uniform(0, 2 * np.pi))[:, :2]
    contacts = grid[inside(grid)]
    cloud = np.column_stack([contacts, np.full(len(contacts), height)])
    return cloud + rng.normal(scale=0.0005, size=cloud.shape) + [0.55, 0.0, 0.0]


def write_synthetic(root: Path, n_visual: int, n_tactile: int, seed: int = 0) -> None:
    from recognition.clouds import write_cloud

    rng = np.random.default_rng(seed)
    for name in SYNTHETIC:
        for i in range(n_visual):
            write_cloud(root / "visual" / name / f"{i:03d}.pcd", synthetic_visual(name, rng))
        for i in range(n_tactile):
            write_cloud(root / "tactile" / name / f"{i:03d}.pcd", synthetic_tactile(name, rng))


def write_sim(root: Path, n_visual: int, n_tactile: int, seed: int = 0) -> None:
    from drivers.sim.camera import capture_object_views, object_placements
    from drivers.sim.catalog import builtin_object
    from drivers.sim.objects import builtin_object_names
    from drivers.sim.world import World
    from recognition.clouds import write_cloud

    for number, name in enumerate(builtin_object_names()):
        started = time.perf_counter()
        for view in capture_object_views(name, n_views=n_visual, n_poses=2, seed=seed, frame="base"):
            write_cloud(root / "visual" / name / f"{view.index:03d}.pcd", view.points)
        rng = np.random.default_rng([seed, number, 1])
        modules = (np.stack(np.meshgrid(np.arange(6), np.arange(6)), axis=-1).reshape(-1, 2) - 2.5) * PITCH
        for i, (x, y, yaw) in enumerate(object_placements(n_tactile, rng)):
            world = World()
            world.add(builtin_object(name), (x, y), yaw)
            low, high = world.objects[0].world_bounds()
            # presses at the vertices of a 1 cm grid over the object (the seed's step); each press touches the
            # modules whose surface lies within the pad compliance of the highest point under the skin
            xs = np.arange(low[0], high[0] + GRID_STEP, GRID_STEP) + rng.uniform(-GRID_STEP / 2, GRID_STEP / 2)
            ys = np.arange(low[1], high[1] + GRID_STEP, GRID_STEP) + rng.uniform(-GRID_STEP / 2, GRID_STEP / 2)
            points = []
            for vertex in np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2):
                xy = vertex + modules
                z = world.height_at(xy)
                touched = (z > world.table_height + 0.001) & (z >= z.max() - COMPLIANCE)
                points.append(np.column_stack([xy[touched], z[touched]]))
            cloud = np.unique(np.round(np.vstack(points), 5), axis=0)
            write_cloud(root / "tactile" / name / f"{i:03d}.pcd", cloud)
        print(f"  {name}: {time.perf_counter() - started:.1f} s", file=sys.stderr)


# -- measurements ----------------------------------------------------------------------------------------------


@contextlib.contextmanager
def cache_home(path: Path) -> Iterator[None]:
    before = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(path)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("XDG_CACHE_HOME", None)
        else:
            os.environ["XDG_CACHE_HOME"] = before


def timed_evaluate(argv: list[str]) -> float:
    import io

    from vtac.cli import main

    out = io.StringIO()
    started = time.perf_counter()
    with contextlib.redirect_stdout(out):
        code = main(argv)
    elapsed = time.perf_counter() - started
    if code != 0:
        raise SystemExit(f"vtac {' '.join(argv)} failed with exit code {code}")
    print("    " + "\n    ".join(out.getvalue().strip().splitlines()))
    return elapsed


def serial_reference(data: Path, descriptor: str, sample: int = 24) -> float:
    """Seconds per cloud (equalize + descriptor, one process, one BLAS thread) over a sample of both datasets."""
    from recognition.clouds import list_dataset, load_points
    from recognition.descriptors import make_descriptor
    from recognition.equalize import Equalizer
    from recognition.transfer._base import single_threaded_blas

    visual, tactile = list_dataset(data / "visual"), list_dataset(data / "tactile")
    n_visual = round(sample * len(visual) / (len(visual) + len(tactile)))
    picks = visual[:: max(1, len(visual) // n_visual)][:n_visual] + tactile[:: max(1, len(tactile) // (sample - n_visual))]
    clouds = [load_points(path) for _, path in picks]
    equalizer, describe = Equalizer(), make_descriptor(descriptor)
    with single_threaded_blas():
        started = time.perf_counter()
        for cloud in clouds:
            describe.compute(equalizer.transform([cloud])[0])
        return (time.perf_counter() - started) / len(clouds)


def classification_speed(data: Path, descriptor: str, workers: int | None, cache_root: Path) -> None:
    from sklearn.svm import SVC

    from recognition.cache import DescriptorCache
    from recognition.evaluate import describe_dataset
    from recognition.pipeline import fit_recognizer, make_config

    cache = DescriptorCache(cache_root)
    source, ys = describe_dataset(data / "visual", [descriptor], workers=workers, cache=cache)
    target, _ = describe_dataset(data / "tactile", [descriptor], workers=workers, cache=cache)
    Xs, Xt = source[descriptor], target[descriptor]
    config = make_config("tl-cmr", descriptor=descriptor, transfer="gfk", classifier="svm-rbf")
    started = time.perf_counter()
    recognizer = fit_recognizer(config, Xs, ys, Xt)
    fit_time = time.perf_counter() - started
    reference = SVC(kernel="rbf", C=10.0, gamma="scale").fit(Xs, ys)

    def median_time(fn: Callable[[], object], repeats: int = 30) -> float:
        fn()
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return statistics.median(times)

    ours = median_time(lambda: recognizer.predict_features(Xt))
    plain = median_time(lambda: reference.predict(Xt))
    print(f"  fit tl-cmr {descriptor}+gfk+svm-rbf on {len(Xs)} + {len(Xt)} descriptors: {1e3 * fit_time:.0f} ms")
    print(f"  classify {len(Xt)} tactile descriptors (labels + per-class scores): {1e3 * ours:.2f} ms  (target < 20 ms)")
    print(f"  reference: scikit-learn RBF SVC predict on raw descriptors: {1e3 * plain:.2f} ms  (ratio {ours / plain:.2f})")
    figure("recognition", f"classify {len(Xt)} tactile descriptors", 1e3 * ours, "ms", target="< 20 ms",
           reference=1e3 * plain, reference_name="scikit-learn SVC predict")


def accuracy_tables(data: Path, workers: int | None, cache_root: Path) -> None:
    from recognition.cache import DescriptorCache
    from recognition.descriptors import DESCRIPTORS
    from recognition.evaluate import cross_validate_features, describe_dataset, evaluate_features
    from recognition.pipeline import SEED_DESCRIPTORS

    descriptors = [d for d in SEED_DESCRIPTORS if d in DESCRIPTORS]
    cache = DescriptorCache(cache_root)
    for equalize in (False, True):
        source: dict[str, np.ndarray] = {}
        target: dict[str, np.ndarray] = {}
        for name in descriptors:
            try:
                s, ys = describe_dataset(data / "visual", [name], equalize=equalize, workers=workers, cache=cache)
                t, yt = describe_dataset(data / "tactile", [name], equalize=equalize, workers=workers, cache=cache)
            except Exception as exc:  # a descriptor that fails on some cloud is reported, the others still run
                print(f"  {name} (equalization {'on' if equalize else 'off'}) failed: {type(exc).__name__}: {exc}")
                continue
            source[name], target[name] = s[name], t[name]
        if not source:
            continue
        evaluation = evaluate_features(source, ys, target, yt, equalize=equalize)
        print(f"\n  cross-modal, equalization {'on' if equalize else 'off'}:")
        print("    " + "\n    ".join(evaluation.table().splitlines()))
        if equalize:
            for name, features, labels in (("visual", source, ys), ("tactile", target, yt)):
                cv = cross_validate_features(features, labels, classifiers=["1nn", "5nn", "svm-rbf"], folds=10, equalize=True)
                cells = ", ".join(f"{r.descriptor} {r.classifier} {100 * r.accuracy:.1f}" for r in cv.results)
                print(f"  monomodal 10-fold {name}: {cells}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, help="dataset directory (generated there when missing, reused otherwise)")
    parser.add_argument("--sim", action="store_true", help="objects of the simulated world instead of synthetic shapes")
    parser.add_argument("--descriptor", default=None, help="descriptor of the timed pipeline (default: clue, else esf)")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--table", action="store_true", help="also print the accuracy tables")
    args = parser.parse_args()

    from recognition.descriptors import DESCRIPTORS
    from recognition.features import default_workers

    descriptor = args.descriptor or ("clue" if "clue" in DESCRIPTORS else "esf")
    workers = args.workers or default_workers()
    with tempfile.TemporaryDirectory(prefix="vtac-bench-") as scratch:
        data = args.data or Path(scratch) / "data"
        if not (data / "visual").is_dir():
            print(f"generating the {'simulated' if args.sim else 'synthetic'} dataset in {data} ...", file=sys.stderr)
            started = time.perf_counter()
            (write_sim if args.sim else write_synthetic)(data, 40, 5)
            print(f"  generated in {time.perf_counter() - started:.1f} s", file=sys.stderr)
        n_visual = sum(1 for _ in (data / "visual").rglob("*.pcd"))
        n_tactile = sum(1 for _ in (data / "tactile").rglob("*.pcd"))
        print(f"dataset: {n_visual} visual + {n_tactile} tactile clouds, {workers} workers, descriptor {descriptor}")

        argv = ["evaluate", "--source", str(data / "visual"), "--target", str(data / "tactile"), "--descriptor", descriptor,
                "--transfer", "gfk", "--classifier", "svm-rbf", "--workers", str(workers), "--quiet"]
        cache_root = Path(scratch) / "cache"
        with cache_home(cache_root):
            print("\n1. vtac evaluate, one pipeline, cold cache:")
            load_before = os.getloadavg()[0]
            cold = timed_evaluate(argv)
            load_after = os.getloadavg()[0]
            print(f"  cold: {cold:.1f} s  (target < 60 s); 1-min load average {load_before:.1f} before, {load_after:.1f} after")
            figure("recognition", f"vtac evaluate, {n_visual} + {n_tactile} clouds, cold cache", cold, "s", target="< 60 s")
            per_cloud = serial_reference(data, descriptor)
            ideal = per_cloud * (n_visual + n_tactile) / workers
            print(f"  reference, same run: equalize + {descriptor} = {1e3 * per_cloud:.0f} ms per cloud in one process "
                  f"-> {ideal:.1f} s for {n_visual + n_tactile} clouds on {workers} idle cores; cold / that = {cold / ideal:.2f}")
            print("   warm cache:")
            warm = timed_evaluate(argv)
            print(f"  warm: {warm:.2f} s  (cold / warm = {cold / warm:.1f})")
            print("\n2. classification speed:")
            classification_speed(data, descriptor, workers, cache_root / "vtac")
            if args.table:
                print("\n3. accuracy tables:")
                accuracy_tables(data, workers, cache_root / "vtac")
    return 0


if __name__ == "__main__":
    sys.exit(main())
