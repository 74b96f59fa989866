"""The simulated arm's cost with the cell's imperfections (drivers.sim.imperfections) against the exact arm.

Run by hand: ``.venv/bin/python bench/imperfections.py [--rounds 5]``. One workload, an
exploration's arm commands without the skin and the recording: a 4 x 4 grid of vertices
1.5 cm apart over a built-in object, at each a travel above the vertex, a guarded press
stopped by the skin (4 N on a module, 30 N on the skin) or by depth, and a retract. It runs
on arms that differ in one imperfection at a time, then all of them
(``Imperfections.default()``), interleaved round by round; the figure is the process CPU
time per simulated second (best of the rounds: on a shared machine it stays near the idle
machine's), and its ratio to the exact arm's.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from drivers.arm.base import ImpedanceParams, StopCondition, pose
from drivers.sim.arm import SimArm
from drivers.sim.catalog import builtin_object
from drivers.sim.imperfections import Imperfections
from drivers.sim.skin_forces import ReportedForces
from drivers.sim.world import World

CELL_SEED = 0
SKIN_SEED = 0
STIFFNESS = ImpedanceParams(stiffness=(2000.0, 2000.0, 1000.0, 200.0, 200.0, 200.0))


def variants() -> dict[str, dict[str, Any]]:
    imperfect = Imperfections.default()
    full = imperfect.arm_options(CELL_SEED)
    full["stop_forces"] = ReportedForces(SKIN_SEED, **imperfect.skin_options())
    geometry = {k: full[k] for k in ("true_module_positions", "T_ee_skin")}
    return {
        "exact": {},
        "geometry": geometry,
        "geometry + stop forces": {**geometry, "stop_forces": full["stop_forces"]},
        "geometry + latency": {**geometry, "measurement_latency_s": full["measurement_latency_s"]},
        "geometry + pose noise": {**geometry, "pose_noise_std": full["pose_noise_std"]},
        "geometry + wrench noise": {**geometry, "wrench_noise_std": full["wrench_noise_std"]},
        "Imperfections.default()": full,
    }


def workload(options: dict[str, Any]) -> tuple[float, float]:
    """(simulated seconds, CPU seconds) of the grid on a fresh arm with ``options``."""
    world = World()
    world.add(builtin_object("mouse"), (0.55, 0.0), 0.4)
    world.raster()
    arm = SimArm(world, seed=1, start_position=(0.55, 0.0, 0.15), **options)
    arm.connect()
    arm.set_impedance(STIFFNESS)
    t0, cpu = arm.time_s, time.process_time()
    for x in np.linspace(0.53, 0.575, 4):
        for y in np.linspace(-0.0225, 0.0225, 4):
            arm.move_to(pose((x, y, 0.12)), 0.1)
            arm.press(StopCondition(depth=0.1, timeout=10.0, force_above=38.0, module_force_above=4.0, skin_force_above=30.0),
                      speed=0.02)
            arm.move_to(pose((x, y, 0.12)), 0.1)
    return arm.time_s - t0, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    configurations = variants()
    workload({})  # imports, caches
    best: dict[str, float] = {}
    simulated: dict[str, float] = {}
    for _ in range(args.rounds):
        for name, options in configurations.items():
            sim, cpu = workload(options)
            simulated[name] = sim
            best[name] = min(best.get(name, float("inf")), cpu / sim)
    exact = best["exact"]
    for name in configurations:
        print(f"{name:26s} {simulated[name]:6.2f} s simulated  {best[name] * 1e3:5.1f} ms CPU per simulated s  "
              f"x{best[name] / exact:.3f}")


if __name__ == "__main__":
    main()
