"""A procedurally generated visual library for the scale benchmark: many objects, a few camera views each.

Object ``k`` of a library is drawn from ``numpy.random.default_rng([seed, k])``: one of nine
families built from the simulator's primitives (:mod:`drivers.sim.objects`, the same ones the
``shapes-a``/``shapes-b`` sets are made of) with its dimensions drawn in ranges a tabletop tool
spans (footprint 15-140 mm, height 3-45 mm). Its views are rendered as ``vtac capture``
renders them (:func:`drivers.sim.camera.capture_object_views`, the handheld default
:class:`~drivers.sim.camera.ViewRig`) and written as ``DIR/<label>/NNN.pcd`` with the geometry
sidecar ``NNN.json``. Writing is resumable: an object whose views all exist is skipped.
"""

from __future__ import annotations

import concurrent.futures as cf
import sys
from pathlib import Path

import numpy as np

# Run as a script, this directory comes first on sys.path, and bench/recognition.py would shadow the package.
if sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path.pop(0)

FAMILIES = ("box", "cylinder", "ring", "dome", "wedge", "cross", "ell", "bar", "frame")


def procedural_object(k: int, seed: int = 0):  # -> drivers.sim.objects.ObjectModel
    """Object ``k`` of the library of ``seed``: its family and dimensions (metres) drawn from ``[seed, k]``."""
    from drivers.sim.object_sets import frame, wedge
    from drivers.sim.objects import ObjectModel, box, cylinder, dome, hex_bar, ring

    rng = np.random.default_rng([seed, k])
    family = FAMILIES[k % len(FAMILIES)]
    length, width = sorted(rng.uniform(0.015, 0.14, size=2))[::-1]
    height = float(rng.uniform(0.003, 0.045))
    if family == "box":
        parts = [box(length, width, height)]
    elif family == "cylinder":
        parts = [cylinder(length / 2, height)]
    elif family == "ring":
        outer = max(length / 2, 0.02)
        parts = [ring(outer * rng.uniform(0.4, 0.8), outer, height)]
    elif family == "dome":
        parts = [dome(length / 2, width / 2, height)]
    elif family == "wedge":
        parts = [wedge(length, width, height)]
    elif family == "cross":
        bar = max(width / 4, 0.008)
        parts = [box(length, bar, height), box(bar, max(width, 2 * bar), height)]
    elif family == "ell":
        bar = max(width / 3, 0.008)
        parts = [box(length, bar, height, centre=(0.0, -width / 2)), box(bar, width, height, centre=(-length / 2, 0.0))]
    elif family == "bar":
        parts = [hex_bar(max(width / 4, 0.006), length)]
    else:
        parts = frame(max(length, 0.04), max(width, 0.04), max(min(length, width) / 5, 0.006), height)
    label = f"p{k:04d}-{family}"
    return ObjectModel(label, parts, f"procedural {family} {1000 * length:.0f} x {1000 * width:.0f} x {1000 * height:.0f} mm")


def _write_object(k: int, seed: int, views: int, root: Path) -> int:
    from drivers.sim.camera import capture_object_views
    from recognition.clouds import write_cloud
    from recognition.geometry import CloudGeometry, write_geometry

    model = procedural_object(k, seed).normalised()
    folder = root / model.name
    if folder.is_dir() and all((folder / f"{i:03d}.json").exists() for i in range(views)):
        return 0
    for view in capture_object_views(model.name, n_views=views, n_poses=1, seed=seed, model=model):
        path = folder / f"{view.index:03d}.pcd"
        write_cloud(path, view.points)
        # the sidecar last: its presence says the view is complete (what the resume test above reads)
        write_geometry(path, CloudGeometry.of_camera_view(view.frame, view.table_normal, view.table_offset, np.eye(4)))
    return views


def build_library(root: str | Path, classes: int, views: int, seed: int = 0, jobs: int = 1) -> int:
    """Render ``classes`` objects x ``views`` views into ``root``; returns the number of clouds rendered now."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    if jobs <= 1:
        return sum(_write_object(k, seed, views, root) for k in range(classes))
    with cf.ProcessPoolExecutor(max_workers=jobs) as pool:
        return sum(pool.map(_write_object, range(classes), [seed] * classes, [views] * classes, [root] * classes))


if __name__ == "__main__":
    import argparse
    import time

    parser = argparse.ArgumentParser(description="render a procedural visual library DIR/<label>/NNN.pcd")
    parser.add_argument("root")
    parser.add_argument("--classes", type=int, default=500)
    parser.add_argument("--views", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=1)
    args = parser.parse_args()
    start = time.perf_counter()
    made = build_library(args.root, args.classes, args.views, args.seed, args.jobs)
    print(f"{made} clouds rendered in {time.perf_counter() - start:.0f} s", file=sys.stderr)
