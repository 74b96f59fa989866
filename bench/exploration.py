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
- the replay of the session (devices rebuilt from the file, cloud recomputed);
- the standard messages' cost: the time the session spent writing ``view.mcap`` (timed inside
  the session, which writes it at its end) against the rest of its wall time (target <= 10 %);
- with ``--live``, a second session served live to a Foxglove WebSocket client in this process:
  messages sent and received per channel, the skin frames' rate, and its wall time against the
  first session's.

Usage: ``python bench/exploration.py [--object cup_mat] [--step 0.01] [--seed 0] [--live]``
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
    from drivers.sim.arm import SimArm
    from exploration.recording_reader import read_session_file

    log = read_session_file(session)
    arm = SimArm(world, **(arm_options or {}))  # type: ignore[arg-type]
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


class _TimedFeed:
    """A :class:`exploration.viewlog.ViewFeed` that sums the wall time the session's threads spend in it."""

    seconds = 0.0

    original: type = object  # exploration.viewlog.ViewFeed, set by _standard_messages

    def __init__(self, *args: object, **kwargs: object) -> None:
        self._feed = _TimedFeed.original(*args, **kwargs)

    def _timed(self, name: str, *args: object) -> object:
        start = time.perf_counter()
        try:
            return getattr(self._feed, name)(*args)
        finally:
            _TimedFeed.seconds += time.perf_counter() - start

    def record(self, *args: object) -> None:
        self._timed("record", *args)

    def frame(self, *args: object) -> None:
        self._timed("frame", *args)

    def finish(self, *args: object) -> object:
        return self._timed("finish", *args)

    def discard(self) -> None:
        self._feed.discard()


def _standard_messages(enabled: bool) -> None:
    """Sessions from here on write view.mcap (timed) or no standard messages at all (the reference).

    The session module binds ``ViewFeed`` and ``finish_view`` at import, so they are replaced there.
    """
    import exploration.session
    import exploration.viewlog

    session = exploration.session
    feed, finish = exploration.viewlog.ViewFeed, exploration.viewlog.finish_view  # the originals: viewlog is never patched
    _TimedFeed.original = feed
    if enabled:
        session.ViewFeed, session.finish_view = _TimedFeed, finish  # type: ignore[misc,assignment]
    else:

        class _NoFeed:
            def __init__(self, *args: object, **kwargs: object) -> None: ...
            def record(self, *args: object) -> None: ...
            def frame(self, *args: object) -> None: ...

        session.ViewFeed = _NoFeed  # type: ignore[misc,assignment]
        session.finish_view = lambda *args, **kwargs: None  # type: ignore[assignment]


def live_session(config: object, output: Path, seed: int, arm_options: dict | None, object_name: str) -> dict:
    """A session served to a Foxglove WebSocket client subscribed to every channel: what was sent and received."""
    import json
    import struct
    import threading
    from collections import Counter

    from websockets.sync.client import connect

    from exploration.live import FoxgloveSink, LiveStandard
    from exploration.session import run_session
    from vtac.app.cell import simulated_devices

    sink = FoxgloveSink(port=0)
    live = LiveStandard([sink])
    received: Counter[str] = Counter()
    stop = threading.Event()

    def client() -> None:
        with connect(sink.url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:  # type: ignore[list-item]
            topics: dict[int, str] = {}
            while not stop.is_set():
                try:
                    frame = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(frame, str):
                    op = json.loads(frame)
                    if op.get("op") == "advertise":
                        wanted = []
                        for channel in op["channels"]:
                            topics[len(topics) + 1] = channel["topic"]
                            wanted.append({"id": len(topics), "channelId": channel["id"]})
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": wanted}))
                elif frame[0] == 0x01:
                    received[topics[struct.unpack_from("<I", frame, 1)[0]]] += 1

    thread = threading.Thread(target=client, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not sink.subscribed() and time.monotonic() < deadline:
        time.sleep(0.05)
    with simulated_devices(object_name, (0.55, 0.0, 0.3), seed=seed, arm_options=arm_options or {}) as devices:
        result = run_session(config, devices, output, live=live)  # type: ignore[arg-type]
    deadline = time.monotonic() + 30
    while received != sink.sent and time.monotonic() < deadline:
        time.sleep(0.05)
    stop.set()
    thread.join(5)
    live.close()
    return {"result": result, "sent": dict(sink.sent), "received": dict(received), "errors": live.errors}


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
    parser.add_argument("--live", action="store_true", help="also run a session served live to a Foxglove WebSocket client")
    parser.add_argument("--exact", action="store_true",
                        help="exact simulated devices (default: the imperfections of [sim], docs/simulated-cell.md)")
    args = parser.parse_args()

    from drivers.sim.imperfections import Imperfections
    from exploration.config import SessionConfig
    from exploration.replaying import replay_session
    from exploration.session import run_session
    from vtac.app.cell import session_imperfections, simulated_cell, simulated_devices

    _standard_messages(True)

    config = SessionConfig(seed=args.seed).replace(
        object__name=args.object, object__pose=(0.55, 0.0, 0.3), grid__step=args.step, table__height=0.0
    )
    with tempfile.TemporaryDirectory() as directory:
        output = Path(directory) / "session"
        arm_options = None
        if args.pads == "fast":
            from drivers.sim.pads import PadParams

            arm_options = {"pads": PadParams(footprint_samples=1, shear=False)}
        imperfect = Imperfections.perfect() if args.exact else session_imperfections()
        cell_options = {"seed": args.seed, "arm_options": arm_options or {}, "imperfections": imperfect}
        cpu = _cpu_with_children()
        devices, cell = simulated_cell(args.object, (0.55, 0.0, 0.3), **cell_options)  # type: ignore[arg-type]
        with devices:
            world = cell.world
            result = run_session(config, devices, output)
        cpu = _cpu_with_children() - cpu  # the simulated arm and skin run in child processes, joined on close
        assert result.abort is None, result.abort
        sim = result.sim_duration_s or 0.0
        size = result.session.stat().st_size
        ref_sim, ref_wall, ref_cpu = arm_only_reference(
            result.session, world, {**imperfect.arm_options(0), **(arm_options or {})}
        )
        replay_wall = time.perf_counter()
        replayed = replay_session(output, Path(directory) / "replay.pcd")
        replay_wall = time.perf_counter() - replay_wall
        view_size = (output / "view.mcap").stat().st_size
        # The reference: the same session without standard messages, then with them again (the host's load
        # drifts: the ratio is taken against the mean of the two sessions with them).
        _standard_messages(False)
        with simulated_devices(args.object, (0.55, 0.0, 0.3), **cell_options) as devices:  # type: ignore[arg-type]
            without = run_session(config, devices, Path(directory) / "without")
        _standard_messages(True)
        with simulated_devices(args.object, (0.55, 0.0, 0.3), **cell_options) as devices:  # type: ignore[arg-type]
            again = run_session(config, devices, Path(directory) / "again")
        live = live_session(config, Path(directory) / "live", args.seed, arm_options, args.object) if args.live else None

    what = f"{args.object}, step {args.step * 100:.1f} cm, {result.vertices} vertices, {result.points} points"
    print(f"exploration benchmark ({args.pads} pads, {'exact devices' if args.exact else 'imperfect devices'}): {what}")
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
    with_view = (result.duration_s + again.duration_s) / 2
    overhead = (with_view / without.duration_s - 1) * 100
    inside = _TimedFeed.seconds / 2  # per session with them
    print(f"  standard messages (view.mcap, {view_size / 1e6:.2f} MB): session wall {result.duration_s:.2f} s and "
          f"{again.duration_s:.2f} s with them, {without.duration_s:.2f} s without: {overhead:+.1f} % (target <= 10 %)")
    print(f"  standard messages: {inside:.2f} s per session inside the view feed on the session's threads "
          f"({inside / without.duration_s * 100:.1f} % of the session without them)")
    if live is not None:
        frames = live["sent"].get("/skin/forces", 0)
        lost = {t: n - live["received"].get(t, 0) for t, n in live["sent"].items() if live["received"].get(t, 0) != n}
        live_wall = live["result"].duration_s
        print(f"  live view: {sum(live['sent'].values())} messages sent, {sum(live['received'].values())} received, "
              f"lost {lost or 'none'}, errors {live['errors']}")
        print(f"  live view: skin frames {frames} in {live_wall:.2f} s = {frames / live_wall:.0f} Hz; "
              f"session wall with live view / without {live_wall / result.duration_s:.2f}")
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
        f"{name}: standard messages",
        overhead,
        "% of session wall time",
        target="<= 10 %",
        reference=without.duration_s,
        reference_name="session wall seconds without them",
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
