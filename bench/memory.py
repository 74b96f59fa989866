"""Peak memory and time of ``vtac describe`` (equalization + CLUE) on big synthetic clouds.

    .venv/bin/python bench/memory.py [--points 100000 500000 5000000] [--descriptor clue] [--no-equalize]

Each cloud (points uniformly on the surface of a 10 x 6 x 4 cm box, 0.5 mm noise, seeded) is
written as ``.npy`` and described by ``vtac describe`` in a child process; the figures are
the child's peak resident set size (``ru_maxrss`` of the waited-for child) and its wall time.
Extra arguments after ``--`` go to ``vtac describe`` (e.g. ``-- --max-points 50000``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _figures import figure  # noqa: E402


def box_surface(n: int, seed: int = 0, size: tuple[float, float, float] = (0.10, 0.06, 0.04)) -> np.ndarray:
    """``n`` points uniformly on the surface of an axis-aligned box (metres), with 0.5 mm Gaussian noise."""
    rng = np.random.default_rng(seed)
    a, b, c = size
    areas = np.array([b * c, b * c, a * c, a * c, a * b, a * b])
    face = rng.choice(6, size=n, p=areas / areas.sum())
    u, v = rng.random(n), rng.random(n)
    points = np.empty((n, 3))
    axis = face // 2  # the coordinate fixed on the face
    side = face % 2
    extents = np.array(size)
    for k in range(3):
        on = axis == k
        others = [j for j in range(3) if j != k]
        points[on, k] = side[on] * extents[k]
        points[on, others[0]] = u[on] * extents[others[0]]
        points[on, others[1]] = v[on] * extents[others[1]]
    return points + rng.normal(scale=0.0005, size=points.shape)


def measure(cloud: Path, extra: list[str]) -> tuple[int, float, float, str]:
    """(exit code, peak RSS in MB, wall seconds, last stderr line) of ``vtac describe`` on one cloud, in a child."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    started = time.perf_counter()
    with tempfile.TemporaryFile("w+") as err:
        child = subprocess.Popen([sys.executable, "-m", "vtac", "describe", str(cloud), *extra], env=env,
                                 stdout=subprocess.DEVNULL, stderr=err)  # fmt: skip
        _, status, usage = os.wait4(child.pid, 0)  # this child's own peak, not the largest of all children so far
        child.returncode = os.waitstatus_to_exitcode(status)
        elapsed = time.perf_counter() - started
        err.seek(0)
        lines = err.read().strip().splitlines()
    return child.returncode, usage.ru_maxrss / 1024, elapsed, lines[-1] if lines else ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, nargs="+", default=[100_000, 500_000, 5_000_000])
    parser.add_argument("--descriptor", default="clue")
    parser.add_argument("--no-equalize", action="store_true")
    parser.add_argument("extra", nargs="*", help="arguments passed to vtac describe (after --)")
    args = parser.parse_args(argv)
    extra = ["--descriptor", args.descriptor, *(["--no-equalize"] if args.no_equalize else []), *args.extra]
    print(f"{'points':>10} {'exit':>4} {'peak RSS':>10} {'time':>8}  stderr")
    with tempfile.TemporaryDirectory() as tmp:
        for n in sorted(args.points):
            cloud = Path(tmp) / f"box-{n}.npy"
            np.save(cloud, box_surface(n))
            code, peak_mb, elapsed, err = measure(cloud, extra)
            cloud.unlink()
            print(f"{n:>10} {code:>4} {peak_mb:>8.0f} MB {elapsed:>6.1f} s  {err}", flush=True)
            figure("memory", f"describe {args.descriptor} {n} points peak RSS", peak_mb, "MB", target="< 2048 MB")
            figure("memory", f"describe {args.descriptor} {n} points time", elapsed, "s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
