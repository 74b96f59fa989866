"""Simulated camera speed: one 640 x 480 view (target < 100 ms) and the full capture (600 views, target < 2 min).

Run by hand: ``.venv/bin/python bench/camera.py [--full]``. Prints the time of one
rendered view (ray casts, noise, projector shadows, back-projection), of the
segmentation of that view, and the ratio against a reference measured in the same
run: the bare open3d ray cast of the same 307 200 rays. ``--full`` also times the
whole ``vtac capture`` dataset (15 objects x 40 views over 2 poses, PCD writing
included); without it, the full capture is extrapolated from two objects.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from _figures import figure

from drivers.camera.segmentation import segment_object
from drivers.sim.camera import SimCamera, capture_object_views, look_at
from drivers.sim.catalog import builtin_object
from drivers.sim.objects import builtin_object_names
from drivers.sim.world import World


def write_pcd(path: Path, points: np.ndarray) -> None:
    """Binary PCD through open3d, as ``vtac capture`` writes it."""
    import open3d as o3d

    path.parent.mkdir(parents=True, exist_ok=True)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    o3d.io.write_point_cloud(str(path), cloud, write_ascii=False)


def best_of(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        function()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--full", action="store_true", help="time the full 600-view capture")
    args = parser.parse_args()

    world = World()
    world.add(builtin_object("socket_wrench"), (0.55, 0.0), 0.3)
    camera = SimCamera(world, seed=0)
    T = look_at(np.array([0.25, -0.55, 0.6]), np.array([0.55, 0.0, 0.01]))
    camera.render(T)  # build the scene once
    cpu0 = time.process_time()
    render = best_of(lambda: camera.render(T), 7)
    render_cpu = (time.process_time() - cpu0) / 7
    frame = camera.render(T)
    segment = best_of(lambda: segment_object(frame.points, seed=0), 5)
    rays = np.zeros((camera.intrinsics.width * camera.intrinsics.height, 6), dtype=np.float32)
    directions = camera.intrinsics.pixel_rays().reshape(-1, 3) @ T[:3, :3].T
    rays[:, :3] = T[:3, 3]
    rays[:, 3:] = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    bare = best_of(lambda: world.cast_rays_f32(rays), 7)
    print(
        f"one view      {render * 1e3:6.1f} ms (target < 100 ms), {len(frame.points)} points, "
        f"{render_cpu * 1e3:.1f} ms cpu (all threads)"
    )
    print(f"segmentation  {segment * 1e3:6.1f} ms (table plane RANSAC + Euclidean clusters)")
    print(f"reference     {bare * 1e3:6.1f} ms bare ray cast of 640 x 480 rays   view / ray cast = {render / bare:.1f}")

    with tempfile.TemporaryDirectory() as tmp:
        names = builtin_object_names() if args.full else ["mouse", "hairpin"]
        t0, cpu0 = time.perf_counter(), time.process_time()
        n = 0
        for name in names:
            for view in capture_object_views(name, 40, 2, seed=0):
                write_pcd(Path(tmp) / name / f"{view.index:03d}.pcd", view.points)
                n += 1
        elapsed, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    per_view = elapsed / n
    label = "full capture " if args.full else "capture (extrapolated to 600 views)"
    total = elapsed if args.full else per_view * 600
    print(f"{label} {total:6.1f} s (target < 120 s), {per_view * 1e3:.0f} ms per written view")
    # CPU time (all threads) shows the cost when other work shares the cores and inflates the wall time.
    print(f"cpu time per written view {cpu / n * 1e3:.0f} ms (all threads), {cpu / n * 600:.1f} s for 600 views")
    figure("camera", "one 640x480 view", render * 1e3, "ms", target="< 100 ms", reference=bare * 1e3,
           reference_name="bare ray cast")
    figure("camera", "600-view capture" + ("" if args.full else " (extrapolated)"), total, "s", target="< 120 s")


if __name__ == "__main__":
    main()
