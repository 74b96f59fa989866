"""Simulated arm speed: 1 s of pressing at 1 kHz with the pad model (target <= 50 ms wall, >= 20x real time).

Run by hand: ``.venv/bin/python bench/arm.py``. Prints the wall time of one
simulated second of pressing onto an object (in contact for most of it), the
real-time factor, and the ratio against a reference measured in the same run:
the same press with the pads' surface cache disabled (the surface under every
footprint sample looked up again at every cycle). The process CPU time is printed
too: on a machine shared with other work it stays near the idle-machine wall time.
"""

from __future__ import annotations

import time

from _figures import figure

from drivers.arm.base import ImpedanceParams, StopCondition, pose
from drivers.sim.arm import SimArm
from drivers.sim.catalog import builtin_object
from drivers.sim.world import World
from drivers.skin.base import DEFAULT_T_EE_SKIN


def one_second_press(cache: bool) -> tuple[float, str, float, float]:
    world = World()
    world.add(builtin_object("mouse"), (0.55, 0.0))
    arm = SimArm(world, impedance=ImpedanceParams())
    if not cache:
        arm._pads.lateral_tolerance = -1.0  # every cycle misses the cache
    arm.connect()
    top = 0.032 + float(DEFAULT_T_EE_SKIN[2, 3])
    arm.move_to(pose((0.55, 0.0, top + 0.002)), 0.05)
    arm.world.raster()  # built once per world, not part of the pressing cost
    stop = StopCondition(depth=0.04, timeout=1.0, module_force_above=50.0)  # runs the full second, checks the skin
    t0, cpu0 = time.perf_counter(), time.process_time()
    result = arm.press(stop, speed=0.02)
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    return wall, result.reason, result.duration, cpu


def main() -> None:
    one_second_press(True)  # warm up imports and caches
    runs = [one_second_press(True) for _ in range(5)]
    wall = min(r[0] for r in runs)
    cpu = min(r[3] for r in runs)
    reference = min(one_second_press(False)[0] for _ in range(2))
    reason, simulated = runs[0][1], runs[0][2]
    print(f"simulated {simulated:.3f} s of pressing ({reason}) at 1 kHz, 36 pads x 5 footprint samples")
    print(f"wall      {wall * 1e3:.1f} ms  (target <= 50 ms)   real-time factor {simulated / wall:.0f}x")
    print(f"reference {reference * 1e3:.1f} ms without the surface cache   speed-up {reference / wall:.1f}x")
    # The simulation is single-threaded: its CPU time is what the wall time would be on an idle core.
    print(f"cpu       {cpu * 1e3:.1f} ms of process time (the wall time on an idle core)")
    figure("arm", "1 s of simulated pressing at 1 kHz", wall * 1e3, "ms wall", target="<= 50 ms",
           reference=reference * 1e3, reference_name="without the surface cache")
    figure("arm", "real-time factor of the simulated arm", simulated / wall, "x", target=">= 20x")


if __name__ == "__main__":
    main()
