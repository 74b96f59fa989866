"""Calibration end to end on the simulated devices: how much a geometric calibration improves a tactile cloud.

1. A skin whose modules are off nominal by up to 2 mm and whose mounting is off by 1 mm / 0.5 deg.
2. Force calibration on the simulated indenter rig (through the serial driver) -> calibration A
   (force models, nominal geometry).
3. Geometric calibration on the simulated arm (plate + sphere) -> calibration B (force + geometry).
4. Explorations of built-in objects with the same miscalibrated skin, once with A and once with B, and a
   reference run with a perfectly built skin and A: the mean distance of each cloud to the true object
   surface.

Run by hand (minutes): ``.venv/bin/python bench/calibration.py [--objects mouse,spanner] [--out DIR]``.
Prints measured numbers; nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# This file is named like the package it measures: keep its own folder off the import path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]


def surface_distance(world, points: np.ndarray) -> np.ndarray:  # world: drivers.sim.world.World
    """Signed distance (m) of points to the objects' surfaces, the table excluded (> 0 outside)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for placed in world.objects:
        for v, t in placed.world_parts():
            scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(t.astype(np.uint32)))
    return scene.compute_signed_distance(o3d.core.Tensor(points.astype(np.float32))).numpy().astype(np.float64)


def explore(object_name: str, pose: tuple[float, float, float], calibration: Path, truth, out: Path, seed: int) -> dict:
    from exploration.config import ObjectConfig, SessionConfig, TableConfig
    from exploration.session import run_session
    from vtac.app.cell import simulated_cell

    # The simulated table's height is known: a RANSAC table filter can take a flat object's top for the table.
    config = SessionConfig(
        calibration=str(calibration), seed=seed, object=ObjectConfig(object_name, pose), table=TableConfig(height=0.0)
    )
    arm_options = {"true_module_positions": truth.module_positions_skin, "T_ee_skin": truth.T_ee_skin}
    t0 = time.perf_counter()
    devices, cell = simulated_cell(object_name, pose, seed=seed, arm_options=arm_options, skin_seed=seed)
    with devices:
        result = run_session(config, devices, out)
        signed = surface_distance(cell.world, result.cloud_points)
    distance = np.abs(signed)
    return {
        "points": int(result.points),
        "signed_mean_mm": float(signed.mean() * 1e3),
        "signed_std_mm": float(signed.std() * 1e3),
        "mean_distance_mm": float(distance.mean() * 1e3),
        "median_distance_mm": float(np.median(distance) * 1e3),
        "p95_distance_mm": float(np.percentile(distance, 95) * 1e3),
        "wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", default="mouse,spanner")
    parser.add_argument("--seed", type=int, default=0, help="simulated skin (and session) seed")
    parser.add_argument("--perturbation-seed", type=int, default=1)
    parser.add_argument("--max-offset-mm", type=float, default=2.0, help="largest in-plane module displacement")
    parser.add_argument("--mounting-mm", type=float, default=1.0, help="mounting translation error")
    parser.add_argument("--tilt-deg", type=float, default=0.5, help="mounting tilt error")
    parser.add_argument("--out", default=None, help="keep calibrations and sessions here")
    parser.add_argument("--reuse", action="store_true", help="reuse the calibrations already in --out")
    args = parser.parse_args()

    from calibration.force import fit_force_calibration
    from drivers.skin.base import DEFAULT_T_EE_SKIN, nominal_module_positions
    from vtac.app.benches import (
        SimulatedSkinTruth,
        calibrate_geometry_on_simulated_bench,
        perturbed_skin,
        record_force_on_simulated_rig,
    )

    out = Path(args.out or tempfile.mkdtemp(prefix="vtac-calibration-bench-"))
    out.mkdir(parents=True, exist_ok=True)
    truth = perturbed_skin(
        args.perturbation_seed,
        max_offset_m=args.max_offset_mm * 1e-3,
        mounting_translation_m=args.mounting_mm * 1e-3,
        mounting_tilt_rad=np.radians(args.tilt_deg),
    )
    perfect = SimulatedSkinTruth(nominal_module_positions(), DEFAULT_T_EE_SKIN.copy())

    from calibration.model import SkinCalibration

    path_a, path_b = out / "force-only.json", out / "force-and-geometry.json"
    results: dict[str, dict] = {}
    if args.reuse and path_a.exists() and path_b.exists():
        force_cal, geometry_cal = SkinCalibration.load(path_a), SkinCalibration.load(path_b)
        true_ee = truth.module_positions_ee()
        before = np.linalg.norm(force_cal.module_positions_ee - true_ee, axis=1)
        after = np.linalg.norm(geometry_cal.module_positions_ee - true_ee, axis=1)
        print(
            f"reused {path_a} and {path_b}: module positions rms error {np.sqrt(np.mean(before**2)) * 1e3:.3f} mm nominal -> "
            f"{np.sqrt(np.mean(after**2)) * 1e3:.3f} mm (max {after.max() * 1e3:.3f} mm)",
            flush=True,
        )
    else:
        t0 = time.perf_counter()
        recording = record_force_on_simulated_rig(args.seed)
        force_cal = fit_force_calibration(recording).calibration
        force_cal.save(path_a)
        t_force = time.perf_counter() - t0
        heldout = force_cal.records["force"].details["mean_heldout_rmse_n"]
        print(
            f"force calibration: {recording.n_frames} frames, {t_force:.1f} s wall; mean held-out RMSE "
            f"Fx {heldout[0]:.4f} Fy {heldout[1]:.4f} Fz {heldout[2]:.4f} N",
            flush=True,
        )
        t0 = time.perf_counter()
        run = calibrate_geometry_on_simulated_bench(force_cal, truth, skin_seed=args.seed)
        geometry_cal = run.result.calibration  # type: ignore[attr-defined]
        geometry_cal.save(path_b)
        t_geometry = time.perf_counter() - t0
        print(
            f"geometric calibration: {run.result.presses} presses, {run.sim_time_s:.0f} s simulated, {t_geometry:.0f} s wall; "  # type: ignore[attr-defined]
            f"module positions rms error {run.error_before_rms_m * 1e3:.3f} mm nominal -> {run.error_after_rms_m * 1e3:.3f} mm "
            f"(max {run.error_after_max_m * 1e3:.3f} mm)",
            flush=True,
        )
        results = {
            "force_s": {"wall_s": t_force},
            "geometry": {
                "presses": run.result.presses,  # type: ignore[attr-defined]
                "sim_s": run.sim_time_s,
                "wall_s": t_geometry,
                "rms_before_mm": run.error_before_rms_m * 1e3,
                "rms_after_mm": run.error_after_rms_m * 1e3,
                "max_after_mm": run.error_after_max_m * 1e3,
            },
        }
    for name in args.objects.split(","):
        pose = (0.55, 0.0, 0.3)
        rows = {
            "perfect skin, nominal geometry": explore(name, pose, path_a, perfect, out / f"{name}-perfect", args.seed),
            "miscalibrated skin, nominal geometry": explore(name, pose, path_a, truth, out / f"{name}-nominal", args.seed),
            "miscalibrated skin, calibrated geometry": explore(name, pose, path_b, truth, out / f"{name}-calibrated", args.seed),
        }
        results[name] = rows
        for label, row in rows.items():
            print(
                f"{name:<10} {label:<42} {row['points']:>4} points, mean distance to surface {row['mean_distance_mm']:.3f} mm "
                f"(median {row['median_distance_mm']:.3f}, p95 {row['p95_distance_mm']:.3f}; signed {row['signed_mean_mm']:+.3f} "
                f"+- {row['signed_std_mm']:.3f}), {row['wall_s']:.0f} s wall",
                flush=True,
            )
    (out / "results.json").write_text(json.dumps(results, indent=1))
    print(f"results: {out / 'results.json'}")


if __name__ == "__main__":
    main()
