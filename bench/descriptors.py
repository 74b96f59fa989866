"""Speed of equalization and descriptors against PCL, measured on the same clouds in the same run.

    .venv/bin/python bench/descriptors.py [--pclref /tmp/pclref] [--repeat 5] [CLOUD ...]
    .venv/bin/python bench/descriptors.py --clue-study

Default clouds: the PCL parity fixtures (tests/fixtures/pcl/*.xyz). For every cloud it prints the
median wall time of our equalize, ESF, SHOT and CLUE (ESF, SHOT and CLUE on the equalized cloud,
as the pipelines run them) and, where the reference tool exists, PCL's MLS + VoxelGrid, ESF and
SHOT on the same files (``pclref time``: median of 7 runs). ``pclref`` parses its text input on
every run: the ``load`` column (PCL's VoxelGrid of the same file, dominated by parsing) estimates
that overhead and the ``net`` columns subtract it. Our code runs with BLAS limited to one thread,
like PCL. On a machine shared with other work, ``--cpu`` compares CPU times (ours from
``time.process_time``, PCL's from its child-process usage over its 7 runs) instead of wall times.

``--clue-study`` measures, on synthetic objects, the cross-modal 1-NN accuracy (train on camera
views, test on tactile clouds) of ESF, SHOT, the concatenation and CLUE with several column
scalings: the numbers behind CLUE's default scaling (docs/descriptors.md).
"""

from __future__ import annotations

import argparse
import importlib.util
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _figures import figure  # noqa: E402

from recognition.clouds import load_points  # noqa: E402
from recognition.descriptors import CLUE, ESF, SHOT, Concat, make_descriptor  # noqa: E402
from recognition.descriptors.shot import enclosing_radius  # noqa: E402
from recognition.equalize import equalize  # noqa: E402


def _median_time(fn: Callable[[], object], repeat: int) -> float:
    """Median time of ``fn`` in seconds: CPU time of this process if ``CPU_CLOCK`` else wall time."""
    clock = time.process_time if CPU_CLOCK else time.perf_counter
    times = []
    for _ in range(repeat):
        start = clock()
        fn()
        times.append(clock() - start)
    return float(np.median(times))


def _pcl_ms(pclref: str, *args: object) -> float:
    """PCL's time per run in ms: its own median wall time over 7 runs, or (``CPU_CLOCK``) its mean CPU time."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = subprocess.run([pclref, "time", *map(str, args)], capture_output=True, text=True, timeout=900, check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if CPU_CLOCK:
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        return 1e3 * cpu / 7.0
    return float(result.stdout.split()[0])


CPU_CLOCK = False


def _ours(points: np.ndarray, repeat: int) -> tuple[np.ndarray, float, dict[str, float]]:
    equalized = equalize(points)
    radius = enclosing_radius(equalized)
    shot = SHOT(shot_radius=radius, normal_radius=0.01, normal_orientation="viewpoint")
    clue = CLUE(shot_radius=radius)
    times = {
        "eq": _median_time(lambda: equalize(points), repeat),
        "esf": _median_time(lambda: ESF().compute(equalized), repeat),
        "shot": _median_time(lambda: shot.compute(equalized), repeat),
        "clue": _median_time(lambda: clue.compute(equalized), repeat),
    }
    return equalized, radius, {k: 1e3 * v for k, v in times.items()}


def _pcl(pclref: str, path: Path, eq_file: Path, radius: float) -> dict[str, float]:
    return {
        "eq": _pcl_ms(pclref, "equalize", path),
        "esf": _pcl_ms(pclref, "esf", eq_file),
        "shot": _pcl_ms(pclref, "shot", eq_file, radius, 0.01),
        "load": _pcl_ms(pclref, "voxel", path, 0.005),
        "load_eq": _pcl_ms(pclref, "voxel", eq_file, 0.005),
    }


def benchmark(clouds: list[Path], pclref: str | None, repeat: int) -> None:
    header = f"{'cloud':16s} {'N':>5s} {'M':>5s} | {'eq':>6s} {'esf':>5s} {'shot':>5s} {'clue':>5s} |"
    if pclref:
        header += f" {'PCL eq':>7s} {'esf':>5s} {'shot':>5s} {'load':>5s} |"
        header += f" {'speed-up':>8s} {'net':>5s} | {'esf/PCL':>7s} {'net':>5s}"
    print(header)
    print("-" * len(header))
    rows: list[tuple[str, int, float, float, float, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for path in clouds:
            points = load_points(path)
            equalized, radius, ours = _ours(points, repeat)
            line = f"{path.stem:16s} {len(points):5d} {len(equalized):5d} |"
            line += f" {ours['eq']:6.1f} {ours['esf']:5.1f} {ours['shot']:5.1f} {ours['clue']:5.1f} |"
            if pclref:
                eq_file = Path(tmp) / f"{path.stem}_eq.xyz"
                np.savetxt(eq_file, equalized, fmt="%.7f")
                pcl = _pcl(pclref, path, eq_file, radius)
                mine = ours["eq"] + ours["clue"]
                speedup = (pcl["eq"] + pcl["esf"] + pcl["shot"]) / mine
                speedup_net = (pcl["eq"] - pcl["load"] + pcl["esf"] + pcl["shot"] - 2 * pcl["load_eq"]) / mine
                esf_ratio = ours["esf"] / pcl["esf"]
                esf_ratio_net = ours["esf"] / max(pcl["esf"] - pcl["load_eq"], 1e-3)
                rows.append((path.stem, len(points), speedup, speedup_net, esf_ratio, esf_ratio_net))
                line += f" {pcl['eq']:7.1f} {pcl['esf']:5.1f} {pcl['shot']:5.1f} {pcl['load']:5.1f} |"
                line += f" {speedup:7.1f}x {speedup_net:4.1f}x | {esf_ratio:7.2f} {esf_ratio_net:5.2f}"
            print(line, flush=True)
    clock = "CPU" if CPU_CLOCK else "wall"
    print(f"{clock} ms per cloud (medians); speed-up = (PCL equalize + ESF + SHOT) / (our equalize + CLUE)")
    if rows:
        camera = [r for r in rows if r[0].startswith("cam") and 3000 <= r[1] <= 6000]
        print(f"speed-up, all clouds: median {np.median([r[2] for r in rows]):.1f}x")
        if camera:
            print(
                f"speed-up, 3-6k-point camera clouds: min {min(r[2] for r in camera):.1f}x, "
                f"median {np.median([r[2] for r in camera]):.1f}x (net of PCL's parsing: min {min(r[3] for r in camera):.1f}x)"
            )
        print(
            f"ESF time / PCL's: median {np.median([r[4] for r in rows]):.2f}, max {max(r[4] for r in rows):.2f} "
            f"(net of parsing: median {np.median([r[5] for r in rows]):.2f})"
        )
        if camera:
            figure("descriptors", "equalize + CLUE speed-up over PCL's equalize + ESF + SHOT, 3-6k-point camera clouds",
                   float(np.median([r[2] for r in camera])), "x (median)", target=">= 10x")
        figure("descriptors", "ESF time / PCL's ESF time", float(np.median([r[4] for r in rows])), "(median)",
               target="<= 2")


# ---------------------------------------------------------------- CLUE column-scaling study
def _fixture_module():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("make_pcl_goldens", ROOT / "tests" / "fixtures" / "make_pcl_goldens.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _objects(m, rng: np.random.Generator) -> dict[str, np.ndarray]:  # type: ignore[no-untyped-def]
    """Dense surface samples of the study objects, in an object frame with z up, resting on z = 0."""
    n = 120_000

    def rest(points: np.ndarray) -> np.ndarray:
        return points - np.array([0.0, 0.0, points[:, 2].min()])

    def upright(points: np.ndarray) -> np.ndarray:  # the samplers' cylinder and torus axes are y
        return points[:, [0, 2, 1]]

    return {
        "box": rest(m.box_surface((0.12, 0.08, 0.06), n, rng)),
        "cube": rest(m.box_surface((0.07, 0.07, 0.07), n, rng)),
        "slab": rest(m.box_surface((0.16, 0.10, 0.025), n, rng)),
        "can": rest(upright(m.cylinder_surface(0.04, 0.12, n, rng))),
        "pipe": rest(m.cylinder_surface(0.015, 0.20, n, rng)[:, [1, 0, 2]]),
        "ball": rest(m.sphere_surface(0.05, n, rng)),
        "ring": rest(upright(m.torus_surface(0.055, 0.015, n, rng))),
        "bar": rest(m.box_surface((0.22, 0.03, 0.03), n, rng)),
    }


def _yaw(points: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return points @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]).T


def _camera_view(m, surface: np.ndarray, rng: np.random.Generator, stride: int = 2, distance: float | None = None):  # type: ignore[no-untyped-def]
    """The object on a table seen by a camera 0.6-0.8 m away, 25-55 degrees above the table, camera frame."""
    obj = _yaw(surface, rng.uniform(0, 2 * np.pi))
    elevation = np.radians(rng.uniform(25, 55))
    distance = rng.uniform(0.6, 0.8) if distance is None else distance
    # Camera frame: z forward (toward the object), y down. Rotate the world so that the camera looks along +z.
    ce, se = np.cos(elevation), np.sin(elevation)
    world_to_cam = np.array([[1.0, 0, 0], [0, -se, -ce], [0, ce, -se]])
    centre = np.array([0.0, 0.0, 0.04])
    cam = (obj - centre) @ world_to_cam.T + np.array([0.0, 0.0, distance])
    return m._render(cam, rng, stride)


def camera_clouds(directory: Path, seed: int = 7) -> list[Path]:
    """Full-resolution camera views of the study objects with 3000-5000 points, written as .xyz."""
    m = _fixture_module()
    rng = np.random.default_rng(seed)
    paths = []
    for label, surface in _objects(m, rng).items():
        view = _camera_view(m, surface, rng, stride=1, distance=0.8)
        if len(view) > 5000:
            view = view[rng.choice(len(view), 4500, replace=False)]
        if len(view) < 3000:
            continue
        path = directory / f"cam3-5k_{label}.xyz"
        np.savetxt(path, view, fmt="%.6f")
        paths.append(path)
    return paths


def _tactile(surface: np.ndarray, rng: np.random.Generator, pitch: float = 0.00833) -> np.ndarray:
    """Presses along base -z on a grid: the first surface met in every grid cell, robot base frame."""
    obj = _yaw(surface, rng.uniform(0, 2 * np.pi)) + np.array([0.5, rng.uniform(-0.1, 0.1), 0.0])
    offset = rng.uniform(0, pitch, 2)
    cell = np.floor((obj[:, :2] - offset) / pitch).astype(np.int64)
    order = np.lexsort((-obj[:, 2], cell[:, 1], cell[:, 0]))
    cell, obj = cell[order], obj[order]
    first = np.r_[True, (np.diff(cell, axis=0) != 0).any(axis=1)]
    contacts = obj[first]
    contacts = contacts[contacts[:, 2] > 0.004]  # the plane filter removes the table
    return contacts + rng.normal(0.0, 0.0008, contacts.shape)


def clue_study(n_views: int = 6, n_touches: int = 3, seed: int = 0) -> None:
    m = _fixture_module()
    rng = np.random.default_rng(seed)
    objects = _objects(m, rng)
    visual, tactile, y_visual, y_tactile = [], [], [], []
    for label, surface in objects.items():
        for _ in range(n_views):
            visual.append(equalize(_camera_view(m, surface, rng)))
            y_visual.append(label)
        for _ in range(n_touches):
            tactile.append(equalize(_tactile(surface, rng)))
            y_tactile.append(label)
    variants: dict[str, Callable[[np.ndarray], np.ndarray]] = {
        "ESF": ESF().compute,
        "SHOT (centroid normals)": SHOT().compute,
        "SHOT (PCL viewpoint normals)": SHOT(normal_orientation="viewpoint").compute,
        "concat d_c": Concat().compute,
        "CLUE as published (none)": CLUE(scaling="none", shot_weight=1.0).compute,
        "CLUE unit, w=1.0": CLUE(scaling="unit", shot_weight=1.0).compute,
        "CLUE unit, w=0.95": CLUE(scaling="unit", shot_weight=0.95).compute,
        "CLUE unit, w=0.85": CLUE(scaling="unit", shot_weight=0.85).compute,
        "CLUE unit, w=0.7 (default)": CLUE().compute,
        "CLUE unit, w=0.5": CLUE(scaling="unit", shot_weight=0.5).compute,
        "PFH": make_descriptor("pfh").compute,
        "FPFH": make_descriptor("fpfh").compute,
        "spin image": make_descriptor("si").compute,
    }
    yv, yt = np.array(y_visual), np.array(y_tactile)
    print(f"{len(objects)} objects, {n_views} camera views (train) and {n_touches} tactile clouds (test) each")
    print(f"{'descriptor':30s} {'1-NN':>6s} {'3-NN':>6s}   visual->visual 1-NN (leave-one-out)")
    for name, compute in variants.items():
        xv = np.vstack([compute(c) for c in visual])
        xt = np.vstack([compute(c) for c in tactile])
        d = ((xt[:, None, :] - xv[None, :, :]) ** 2).sum(-1)
        nn1 = (yv[d.argmin(axis=1)] == yt).mean()
        top3 = np.argsort(d, axis=1)[:, :3]
        votes = [max(set(row), key=list(row).count) for row in yv[top3]]
        nn3 = (np.array(votes) == yt).mean()
        dv = ((xv[:, None, :] - xv[None, :, :]) ** 2).sum(-1)
        np.fill_diagonal(dv, np.inf)
        mono = (yv[dv.argmin(axis=1)] == yv).mean()
        print(f"{name:30s} {100 * nn1:5.1f}% {100 * nn3:5.1f}%   {100 * mono:5.1f}%", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("clouds", nargs="*", type=Path)
    parser.add_argument("--pclref", default="/tmp/pclref")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--camera", action="store_true", help="add full-resolution 3-5k-point camera views of 8 objects")
    parser.add_argument(
        "--cpu", action="store_true", help="compare CPU times (ours: this process, PCL: its runs) instead of wall times"
    )
    parser.add_argument("--clue-study", action="store_true", help="cross-modal accuracy of the CLUE scalings instead")
    parser.add_argument("--views", type=int, default=6, help="camera views per object in the study")
    parser.add_argument("--touches", type=int, default=3, help="tactile clouds per object in the study")
    parser.add_argument("--seed", type=int, default=0, help="seed of the study's scenes")
    args = parser.parse_args()
    from threadpoolctl import threadpool_limits

    global CPU_CLOCK
    CPU_CLOCK = args.cpu
    with threadpool_limits(limits=1):
        if args.clue_study:
            clue_study(args.views, args.touches, args.seed)
            return
        clouds = args.clouds or sorted((ROOT / "tests" / "fixtures" / "pcl").glob("*.xyz"))
        pclref = args.pclref if shutil.which(args.pclref) or Path(args.pclref).is_file() else None
        with tempfile.TemporaryDirectory() as tmp:
            if args.camera:
                clouds = [*clouds, *camera_clouds(Path(tmp))]
            benchmark(clouds, pclref, args.repeat)


if __name__ == "__main__":
    main()
