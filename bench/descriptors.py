"""Speed of equalization and descriptors against PCL, measured on the same clouds in the same run.

    .venv/bin/python bench/descriptors.py [--pclref /tmp/pclref] [--repeat 5] [CLOUD ...]

Default clouds: the PCL parity fixtures (tests/fixtures/pcl/*.xyz). For every cloud it prints the
median wall time per cloud of our equalize, ESF, SHOT and CLUE (ESF and SHOT on the equalized
cloud, as the pipelines run them) and, where the reference tool exists, PCL's MLS + VoxelGrid,
ESF and SHOT (``pclref time``: median of 7 runs, on the same input files). ``pclref`` reads its
text input on every run; the ``load`` column (PCL's VoxelGrid on the same file, dominated by
parsing) estimates that overhead, and ``net`` ratios subtract it. Ours run single-threaded (BLAS
limited to one thread) like PCL.
"""

from __future__ import annotations

import argparse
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

from recognition.clouds import load_points  # noqa: E402
from recognition.descriptors import CLUE, ESF, SHOT  # noqa: E402
from recognition.descriptors.shot import enclosing_radius  # noqa: E402
from recognition.equalize import equalize  # noqa: E402


def _median_time(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def _pcl_ms(pclref: str, *args: object) -> float:
    result = subprocess.run([pclref, "time", *map(str, args)], capture_output=True, text=True, timeout=900, check=True)
    return float(result.stdout.split()[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("clouds", nargs="*", type=Path)
    parser.add_argument("--pclref", default="/tmp/pclref")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    clouds = args.clouds or sorted((ROOT / "tests" / "fixtures" / "pcl").glob("*.xyz"))
    pclref = args.pclref if shutil.which(args.pclref) or Path(args.pclref).is_file() else None
    try:
        from threadpoolctl import threadpool_limits

        limiter = threadpool_limits(limits=1)
    except ImportError:  # pragma: no cover - threadpoolctl ships with scikit-learn
        limiter = None

    header = f"{'cloud':16s} {'N':>5s} {'M':>5s} | {'eq':>7s} {'esf':>6s} {'shot':>6s} {'clue':>6s} |"
    if pclref:
        header += f" {'PCL eq':>7s} {'esf':>6s} {'shot':>6s} {'load':>5s} | {'eq+clue x':>9s} {'net':>6s} | {'esf/PCL':>7s} {'net':>5s}"
    print(header)
    print("-" * len(header))
    speedups, speedups_net, esf_ratios, esf_ratios_net = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for path in clouds:
            points = load_points(path)
            equalized = equalize(points)
            radius = enclosing_radius(equalized)
            t_eq = _median_time(lambda: equalize(points), args.repeat)
            t_esf = _median_time(lambda: ESF().compute(equalized), args.repeat)
            shot = SHOT(shot_radius=radius, normal_radius=0.01, normal_orientation="viewpoint")
            t_shot = _median_time(lambda: shot.compute(equalized), args.repeat)
            t_clue = _median_time(lambda: CLUE(shot_radius=radius).compute(equalized), args.repeat)
            row = f"{path.stem:16s} {len(points):5d} {len(equalized):5d} | {1e3 * t_eq:7.1f} {1e3 * t_esf:6.1f} {1e3 * t_shot:6.1f} {1e3 * t_clue:6.1f} |"
            if pclref:
                eq_file = Path(tmp) / f"{path.stem}_eq.xyz"
                np.savetxt(eq_file, equalized, fmt="%.7f")
                p_eq = _pcl_ms(pclref, "equalize", path)
                p_esf = _pcl_ms(pclref, "esf", eq_file)
                p_shot = _pcl_ms(pclref, "shot", eq_file, radius, 0.01)
                load_raw = _pcl_ms(pclref, "voxel", path, 0.005)
                load_eq = _pcl_ms(pclref, "voxel", eq_file, 0.005)
                ours = 1e3 * (t_eq + t_clue)
                speedup = (p_eq + p_esf + p_shot) / ours
                speedup_net = (p_eq - load_raw + p_esf + p_shot - 2 * load_eq) / ours
                esf_ratio = 1e3 * t_esf / p_esf
                esf_ratio_net = 1e3 * t_esf / max(p_esf - load_eq, 1e-3)
                speedups.append((len(points), speedup, speedup_net))
                esf_ratios.append(esf_ratio)
                esf_ratios_net.append(esf_ratio_net)
                row += (
                    f" {p_eq:7.1f} {p_esf:6.1f} {p_shot:6.1f} {load_raw:5.1f} | {speedup:9.1f} {speedup_net:6.1f} |"
                    f" {esf_ratio:7.2f} {esf_ratio_net:5.2f}"
                )
            print(row, flush=True)
    if limiter is not None:
        limiter.unregister()
    print("times in ms (median per cloud); eq+clue x = (PCL equalize + ESF + SHOT) / (our equalize + CLUE)")
    if speedups:
        camera = [s for n, s, _ in speedups if 3000 <= n <= 6000]
        camera_net = [s for n, _, s in speedups if 3000 <= n <= 6000]
        print(f"speed-up eq+CLUE vs PCL eq+ESF+SHOT: median {np.median([s for _, s, _ in speedups]):.1f}x over all clouds", end="")
        if camera:
            print(f"; on 3-5k camera clouds {np.min(camera):.1f}x min, {np.median(camera):.1f}x median (net {np.min(camera_net):.1f}x min)")
        else:
            print()
        print(f"ESF time / PCL ESF time: median {np.median(esf_ratios):.2f} (net of PCL's file parsing {np.median(esf_ratios_net):.2f})")
    _ = speedups_net, esf_ratios_net


if __name__ == "__main__":
    main()
