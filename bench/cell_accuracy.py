"""What each imperfection of the simulated cell costs a tactile cloud: one session per configuration.

Every configuration explores the same objects at the same poses on the simulated cell (the skin of seed 0,
the table at z = 0 known to the session) with one imperfection of ``Imperfections.default()`` on at a
time, then all of them, then all of them with the skin calibrated (``--calibration``: a calibration of
that skin's geometry and forces, e.g. ``vtac calibrate geometry --seed 0 --perturbation-seed 0``). Scored
against the simulator's truth (scoring only): the mean and the 95th percentile of the points' distance to
the object's surface, the mean signed distance (a bias: > 0 above the surface), the points kept.

Run by hand (minutes): ``.venv/bin/python bench/cell_accuracy.py [--objects mouse,spanner] [--calibration
skin.json] [--json out.json]``. Prints measured numbers; nothing is asserted.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

# This file is named like a package it measures: keep its own folder off the import path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

POSES = {"mouse": (0.55, 0.0, 0.4), "spanner": (0.55, 0.0, 0.3), "cup_mat": (0.55, 0.0, 0.0), "hairpin": (0.55, 0.02, 0.3)}
GROUPS = {  # one imperfection at a time: the Imperfections fields it sets from default()
    "module positions": ("module_offset_mm", "module_height_mm"),
    "mounting": ("mounting_mm", "mounting_deg"),
    "on-board conversion": ("optics_error",),
    "pose noise": ("pose_noise_mm", "pose_noise_deg"),
    "latency": ("latency_ms",),
    "wrench noise": ("wrench_noise_n", "wrench_noise_nm"),
}


def configurations(calibration: Path | None) -> list[tuple[str, object, Path | None]]:
    from drivers.sim.imperfections import Imperfections

    default = Imperfections.default()
    rows: list[tuple[str, object, Path | None]] = [("exact", Imperfections.perfect(), None)]
    for name, fields in GROUPS.items():
        rows.append((name, dataclasses.replace(Imperfections.perfect(), **{f: getattr(default, f) for f in fields}), None))
    rows.append(("all (default)", default, None))
    if calibration is not None:
        rows.append(("all, skin calibrated", default, calibration))
    return rows


def _surface_distance():  # -> bench/calibration.py's surface_distance (loaded by path: its name is a package's)
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_calibration", Path(__file__).with_name("calibration.py"))
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.surface_distance


def session(object_name: str, imperfections: object, calibration: Path | None, out: Path, seed: int) -> dict:
    from exploration.config import ObjectConfig, SessionConfig, TableConfig
    from exploration.session import run_session
    from vtac.app.cell import simulated_cell

    pose = POSES[object_name]
    config = SessionConfig(
        calibration=None if calibration is None else str(calibration), seed=seed,
        object=ObjectConfig(object_name, pose), table=TableConfig(height=0.0),
    ).replace(grid__step=0.01)
    devices, cell = simulated_cell(object_name, pose, seed=seed, imperfections=imperfections)
    with devices:
        result = run_session(config, devices, out)
        distance = _surface_distance()(cell.world, result.cloud_points)  # scoring only: the simulator's truth
    absolute = np.abs(distance)
    return {
        "points": int(result.points),
        "mean_mm": float(absolute.mean() * 1e3) if len(absolute) else float("nan"),
        "p95_mm": float(np.percentile(absolute, 95) * 1e3) if len(absolute) else float("nan"),
        "signed_mm": float(distance.mean() * 1e3) if len(distance) else float("nan"),
        "sim_s": float(result.sim_duration_s or 0.0),
        "wall_s": float(result.duration_s),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", default="mouse,spanner")
    parser.add_argument("--calibration", type=Path, default=None, help="the skin calibration of the cell's skin (seed 0)")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    names = args.objects.split(",")
    results: dict[str, dict[str, dict]] = {}
    with tempfile.TemporaryDirectory() as directory:
        for label, imperfections, calibration in configurations(args.calibration):
            results[label] = {}
            for name in names:
                out = Path(directory) / f"{label.replace(' ', '_').replace(',', '')}-{name}"
                results[label][name] = session(name, imperfections, calibration, out, args.seed)
            row = results[label]
            print(f"{label:<24} " + "  ".join(
                f"{n}: {r['mean_mm']:.2f} mm mean, {r['p95_mm']:.2f} p95, {r['signed_mm']:+.2f} signed, {r['points']} pts"
                for n, r in row.items()), flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
