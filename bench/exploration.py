"""Benchmark: a full-grid simulated exploration session against real time.

Runs one session of a built-in object on the default simulated devices (unpaced:
the simulated arm and the simulated skin each in a child process, the skin on a
pseudo-terminal read by the real serial driver in this one, the session recorded
to MCAP), and reports:

- the session's real-time duration: the simulated arm's own clock over the session;
- wall-clock time, and their ratio (target: >= 20x faster than real time);
- a reference measured in the same run: the same arm commands (read back from the
  session file) executed on a fresh simulated arm without skin or recording, so the
  cost of the arm's physics and the cost of everything else are told apart;
- the replay of the session (devices rebuilt from the file, cloud recomputed).

Usage: ``python bench/exploration.py [--object cup_mat] [--step 0.01] [--seed 0]``
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _figures import figure  # bench/ is on the import path while this script starts

# This file is named like the package it measures: keep its own folder off the import path from here on.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]


def arm_only_reference(session: Path, world: object, arm_options: dict | None) -> tuple[float, float, float]:
    """Replay the recorded arm commands on a fresh simulated arm: (simulated seconds, wall seconds, CPU seconds)."""
    from drivers.arm.base import ImpedanceParams, StopCondition
    from drivers.arm.config import ArmConfig, make_arm
    from exploration.recording import read_session_file

    log = read_session_file(session)
    arm = make_arm(ArmConfig(type="sim", **(arm_options or {})), world=world)
    arm.connect()
    start_t = arm.state().time_s
    wall = time.perf_counter()
    cpu = time.process_time()
    for command in log.topic("/arm/command"):
        args = command["args"]
        if command["call"] == "set_impedance":
            arm.set_impedance(ImpedanceParams(stiffness=tuple(args["stiffness"]), damping=tuple(args["damping"])))
        elif command["call"] == "move_to":
            arm.move_to(np.asarray(args["T_base_ee"]), args["speed"], args["timeout"])
        elif command["call"] == "press":
            arm.press(StopCondition(**args["stop"]), args["speed"], tuple(args["direction"]))
    wall = time.perf_counter() - wall
    cpu = time.process_time() - cpu
    return arm.state().time_s - start_t, wall, cpu


def _cpu_with_children() -> float:
    """CPU seconds of this process and of its children that have ended."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--object", default="cup_mat")
    parser.add_argument("--step", type=float, default=0.01)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--pads",
        choices=["default", "fast"],
        default="default",
        help="fast: one footprint sample per pad and no shear in the simulated arm's contact model (cheaper physics)",
    )
    args = parser.parse_args()

    from exploration.config import SessionConfig
    from exploration.devices import simulated_devices
    from exploration.session import replay_session, run_session

    config = SessionConfig(seed=args.seed).replace(
        object__name=args.object, object__pose=(0.55, 0.0, 0.3), grid__step=args.step, table__height=0.0
    )
    with tempfile.TemporaryDirectory() as directory:
        output = Path(directory) / "session"
        arm_options = None
        if args.pads == "fast":
            from drivers.sim.pads import PadParams

            arm_options = {"pads": PadParams(footprint_samples=1, shear=False)}
        cpu = _cpu_with_children()
        with simulated_devices(args.object, (0.55, 0.0, 0.3), seed=args.seed, arm_options=arm_options) as devices:
            world = devices.world
            result = run_session(config, devices, output)
        cpu = _cpu_with_children() - cpu  # the simulated arm and skin run in child processes, joined on close
        assert result.abort is None, result.abort
        sim = result.sim_duration_s or 0.0
        size = result.session.stat().st_size
        ref_sim, ref_wall, ref_cpu = arm_only_reference(result.session, world, arm_options)
        replay_wall = time.perf_counter()
        replayed = replay_session(output, Path(directory) / "replay.pcd")
        replay_wall = time.perf_counter() - replay_wall

    what = f"{args.object}, step {args.step * 100:.1f} cm, {result.vertices} vertices, {result.points} points"
    print(f"exploration benchmark ({args.pads} pads): {what}")
    print(f"  session real-time duration (sim arm clock)  {sim:8.1f} s")
    print(f"  session wall clock                          {result.duration_s:8.2f} s   (CPU, all processes {cpu:.2f} s)")
    print(f"  faster than real time                       {sim / result.duration_s:8.1f} x   (target >= 20 x)")
    print(f"  per vertex: {sim / result.vertices:.2f} s simulated, {result.duration_s / result.vertices * 1e3:.0f} ms wall")
    print(f"  reference, same arm commands, arm alone     {ref_wall:8.2f} s wall for {ref_sim:.1f} s: {ref_sim / ref_wall:.1f} x")
    # The session's CPU time includes the arm process polling for its next call between calls (SPIN_S).
    print(f"  on CPU time (incl. the arm's polling)      session {sim / cpu:.1f} x, arm alone {ref_sim / ref_cpu:.1f} x")
    print(f"  session wall / arm-alone wall               {result.duration_s / ref_wall:8.2f}")
    print(f"  host load average (1 min) at the end        {os.getloadavg()[0]:8.2f}  on {os.cpu_count()} cores")
    print(f"  session file                                {size / 1e6:8.2f} MB ({size / sim / 1e3:.0f} kB per real-time second)")
    print(f"  replay (decode + controller + cloud)        {replay_wall:8.2f} s, identical: {replayed.identical}")
    name = f"{args.object} session, {result.vertices} vertices, {args.pads} pads"
    figure(
        "exploration",
        f"{name}: x real time (wall)",
        sim / result.duration_s,
        "x",
        target=">= 20x",
        reference=ref_sim / ref_wall,
        reference_name="arm alone on the same commands",
    )
    figure(
        "exploration",
        f"{name}: x real time (CPU)",
        sim / cpu,
        "x",
        target=">= 20x",
        reference=ref_sim / ref_cpu,
        reference_name="arm alone on the same commands",
    )
    figure(
        "exploration",
        f"{name}: replay",
        replay_wall,
        "s wall",
        target="identical cloud" if replayed.identical else "NOT identical",
    )


if __name__ == "__main__":
    main()
