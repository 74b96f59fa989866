"""``vtac explore`` and ``vtac replay``: tactile exploration sessions on live or simulated devices."""

from __future__ import annotations

import argparse
import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from vtac import argtypes

EXIT_DAMAGED = 2  # a session file is corrupt and the replayed cloud lacks vertices because of it
EXIT_INCOMPLETE = 3  # the recording stops before the plan's end (aborted, or cut by a crash): as explore's abort
EXIT_DECISION_DIFFERS = 4  # replay --model: the anytime recognizer does not reach the recorded posterior
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT)
EXIT_TERMINATED = 143  # SIGTERM (128 + SIGTERM)
MIN_PRESSES = 5  # exploration.anytime.MIN_PRESSES (a test checks they agree)


def register(subparsers: argparse._SubParsersAction) -> None:
    explore = subparsers.add_parser(
        "explore",
        help="explore an object by touch and write its tactile cloud and session",
        description="Press the tactile skin on a grid over the object (Falco et al. 2019, Algorithm 3). "
        "Defaults run on the simulated arm and skin, through the real drivers.",
    )
    explore.add_argument("-o", "--output", metavar="DIR", help="session directory (cloud.pcd, contacts.npz, session.mcap)")
    explore.add_argument("--config", metavar="TOML", help="session.toml (see docs/exploration.md)")
    explore.add_argument("--resume", metavar="SESSION", help="continue a session after its last completed vertex")
    explore.add_argument("--object", metavar="NAME", help="built-in object on the simulated table (random for the seed)")
    explore.add_argument(
        "--pose", nargs=3, type=argtypes.finite, metavar=("X", "Y", "YAW"), help="object pose on the simulated table (m, m, rad)"
    )
    explore.add_argument("--skin", metavar="SPEC", help="sim | serial:URL | can:INTERFACE:CHANNEL")
    explore.add_argument("--arm", metavar="SPEC", help="sim | fri:HOST:PORT")
    add_link_arguments(explore)
    explore.add_argument("--step", type=argtypes.positive, metavar="M", help="grid step in metres (default 0.01)")
    explore.add_argument("--beta", type=argtypes.positive, metavar="N",
                         help="contact threshold per module in newtons (default 0.8)")
    explore.add_argument("--calibration", metavar="CAL", help="skin calibration file")
    explore.add_argument("--cell-calibration", metavar="CELL",
                         help="cell calibration (table plane, `vtac calibrate table`); RANSAC finds the table without one")
    explore.add_argument("--model", metavar="MODEL", help="recognise the explored object with this trained model")
    explore.add_argument("--stop-at", type=argtypes.probability, metavar="P",
                         help="with --model: stop as soon as the top class reaches probability P in (0, 1] "
                         "(after at least --min-presses presses), and report")
    explore.add_argument("--min-presses", type=argtypes.positive_int, metavar="N",
                         help=f"presses before an early stop (default {MIN_PRESSES})")
    explore.add_argument("--strategy", choices=("grid", "active"),
                         help="press order: grid (the serpentine, default) or active (coarse to fine over the same grid)")
    explore.add_argument("--seed", type=argtypes.seed, metavar="S", help="seed of the simulated object pose and devices")
    explore.add_argument("--pacing", action="store_true", help="run the simulated arm at real-time pace")
    explore.add_argument("--json", action="store_true", help="print a JSON summary on stdout (no live view)")
    explore.add_argument("--live", metavar="VIEW", help="serve the session as it runs: foxglove[:PORT] (Foxglove WebSocket), "
                         "rerun[:URL|FILE.rrd] (needs vtac[rerun]); see docs/visualization.md")
    explore.add_argument("--force", action="store_true",
                         help="replace a cloud.pcd and contacts.npz found in DIR (a recorded session is never replaced)")
    explore.set_defaults(func=run_explore)

    replay = subparsers.add_parser(
        "replay",
        help="rerun a recorded session on replay devices and rebuild its cloud",
        description="Run the exploration controller on devices replayed from a session file; with the recorded "
        "settings the cloud is the recorded one bit for bit, --beta/--calibration recompute it from the raw stream.",
        epilog="Exit status: 0 every planned vertex replayed (or every vertex before an early stop); 2 a session file is "
        "corrupt and the cloud holds only the vertices verified before the damage; 3 the recording stops early (aborted, "
        "or cut by a crash: resume it); 4 with --model, the posterior after some press differs from the recorded one.",
    )
    replay.add_argument("session", metavar="SESSION", help="session directory or .mcap file")
    replay.add_argument("-o", "--output", metavar="CLOUD", help="cloud file to write (default SESSION/replay.pcd)")
    replay.add_argument("--beta", type=argtypes.positive, metavar="N", help="contact threshold in newtons")
    replay.add_argument("--calibration", metavar="CAL", help="recompute forces with this calibration file")
    replay.add_argument("--model", metavar="MODEL",
                        help="feed the replayed presses through this model's anytime recognizer and check that it reaches "
                        "the recorded posterior and decision")
    replay.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    replay.add_argument("--force", action="store_true",
                        help="replace CLOUD and its contacts file if they exist (never the session's own files)")
    replay.set_defaults(func=run_replay)


LINK_OPTIONS = ("baudrate", "bitrate", "data_bitrate", "can_context")


def add_link_arguments(parser: argparse.ArgumentParser) -> None:
    """The skin link's set-up (README: hardware set-up); ``vtac skin monitor/record`` take them too."""
    rate = argtypes.positive_int
    parser.add_argument("--baudrate", type=rate, metavar="BAUD", help="serial skin: baud rate (default 1000000)")
    parser.add_argument("--bitrate", type=rate, metavar="BIT/S", help="CAN skin: bit rate (default 1000000)")
    parser.add_argument("--data-bitrate", type=rate, metavar="BIT/S",
                        help="CAN skin: open the bus as CAN FD with this data-phase bit rate")
    parser.add_argument("--can-context", metavar="NAME",
                        help="CAN skin: section NAME of python-can's config files (~/.canrc, ...) and CAN_*_NAME variables")


def _link_changes(args: argparse.Namespace) -> dict:
    return {f"link__{name}": getattr(args, name) for name in LINK_OPTIONS if getattr(args, name) is not None}


def _config(args: argparse.Namespace):  # -> SessionConfig
    from exploration.config import load_config

    config = load_config(args.config)
    changes = {}
    for name in ("skin", "arm", "seed", "calibration", "cell_calibration"):
        if getattr(args, name) is not None:
            changes[name] = getattr(args, name)
    if args.object is not None:
        changes["object__name"] = args.object
    if args.pose is not None:
        changes["object__pose"] = tuple(args.pose)
    if args.step is not None:
        changes["grid__step"] = args.step
    if args.beta is not None:
        changes["press__beta"] = args.beta
    if args.pacing:
        changes["pacing"] = True
    changes.update(_link_changes(args))
    if args.strategy is not None:
        from exploration.grid import STRATEGY_ORDERS

        changes["grid__order"] = STRATEGY_ORDERS[args.strategy]
    return config.replace(**changes) if changes else config


def _print_summary(summary: dict, stream=None) -> None:
    lines = [
        f"vertices   {summary['completed']} of {summary['vertices']}",
        f"contacts   {summary['contacts']} ({summary['table_points']} on the table, {summary['table_method']} filter)",
        f"points     {summary['points']}",
        f"aborts     {summary['aborts']}",
        f"duration   {summary['duration_s']:.1f} s"
        + (f" (simulated {summary['sim_duration_s']:.1f} s)" if summary.get("sim_duration_s") else ""),
        f"cloud      {summary['cloud']}",
        f"session    {summary['session']}",
    ]
    if "table_note" in summary:
        lines.append(f"table      {summary['table_note']}")
    if summary.get("view"):
        lines.append(f"view       {summary['view']} (Foxglove, ros2 bag play, Rerun)")
    if "recognition" in summary:
        rec = summary["recognition"]
        if rec.get("confidence") is not None:
            when = "stopped early" if rec.get("stopped_early") else "full grid"
            nearest = f", nearest {rec['class']}" if rec.get("rejected") else ""
            lines.append(f"object     {rec['label']} (p {rec['confidence']:.3f}{nearest}, P(unknown) {rec['unknown']:.2f}; "
                         f"{rec['presses']} of {rec['planned']} presses, {when})")
        else:
            score = "" if rec.get("score") is None else f" (score {rec['score']:.3f})"
            lines.append(f"object     {rec['label']}{score}")
        if "reproduced" in rec:
            lines.append(f"decision   {'reproduced' if rec['reproduced'] else 'NOT reproduced'} (recorded: {rec['recorded']})")
    if "identical" in summary:
        lines.append(f"identical  {summary['identical']}")
    print("\n".join(lines), file=stream or sys.stdout, flush=True)  # sys.stdout now, not at import (it may be replaced)


def _terminated_as_interrupted(run: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """SIGTERM during ``run`` is handled as Ctrl-C (:func:`exploration.termination.terminate_as_interrupt`)."""

    @functools.wraps(run)
    def wrapped(args: argparse.Namespace) -> int:
        from exploration.errors import Terminated
        from exploration.termination import terminate_as_interrupt

        with terminate_as_interrupt():
            try:
                return run(args)
            except Terminated:  # before the session started or after it ended: nothing to retract
                print("vtac explore: terminated (SIGTERM)", file=sys.stderr, flush=True)
                return EXIT_TERMINATED

    return wrapped


def _session_config(args: argparse.Namespace) -> tuple[Any, str]:
    """The session's configuration and directory: the recorded ones for ``--resume``, else from the flags."""
    from exploration.errors import ConfigError
    from exploration.sessiondir import check_session_output, read_recorded_session

    if args.resume:
        if args.output and args.output != args.resume:
            raise ConfigError("--resume continues the session in its own directory; leave out -o")
        fixed = [
            f"--{n.replace('_', '-')}"
            for n in ("config", "object", "pose", "step", "beta", "calibration", "cell_calibration", "seed", "strategy")
            if getattr(args, n) is not None
        ]
        if fixed or args.pacing:
            raise ConfigError(f"a resumed session keeps its recorded settings; leave out {' '.join(fixed) or '--pacing'}")
        output = args.resume
        config = read_recorded_session(args.resume).config
        # Only where the devices are and how they are reached may change (a skin re-plugged on another port).
        changes = {k: getattr(args, k) for k in ("skin", "arm") if getattr(args, k) is not None}
        changes.update(_link_changes(args))
        config = config.replace(**changes) if changes else config
    else:
        if args.output is None:
            raise ConfigError("give -o DIR (the session directory)")
        output = args.output
        config = _config(args)
        check_session_output(output, overwrite=args.force)  # before the devices are opened
    return config, output


def _recognizer(args: argparse.Namespace, config: Any) -> tuple[Any, Any]:
    """``--model``'s recognizer and, with a calibrated model, the anytime recognizer of the session (or None)."""
    from exploration.errors import ConfigError

    if (args.stop_at is not None or args.min_presses is not None) and not args.model:
        raise ConfigError("--stop-at and --min-presses decide with a model: give --model MODEL")
    rule = None
    if args.stop_at is not None or args.min_presses is not None:
        from exploration.anytime import StopRule

        # Without --stop-at the posterior is still recorded after every press; 1.0 stops only on certainty.
        rule = StopRule(args.stop_at if args.stop_at is not None else 1.0, args.min_presses or MIN_PRESSES)
    recognizer = anytime = None
    if args.model:  # refused before the arm moves, not after the whole exploration
        from exploration.anytime import AnytimeRecognizer, check_anytime_model
        from recognition.model_io import load_model

        recognizer = load_model(args.model)
        if rule is not None:
            check_anytime_model(recognizer, args.model)
        if recognizer.has_anytime:
            anytime = AnytimeRecognizer(recognizer, config, rule)
    return recognizer, anytime


@_terminated_as_interrupted
def run_explore(args: argparse.Namespace) -> int:
    from exploration.session import recognise, run_session
    from exploration.view import LiveView
    from vtac.app.cell import session_devices

    config, output = _session_config(args)
    recognizer, anytime = _recognizer(args, config)
    live = None
    if args.live:  # before the devices: a port in use or a missing Rerun SDK is refused before the arm moves
        from exploration.live import open_live

        live, where = open_live(args.live)
        print(f"vtac explore: {where}", file=sys.stderr, flush=True)
    try:
        with session_devices(config) as devices:
            with LiveView(devices.skin, config.press.beta, enabled=False if args.json else None) as view:
                result = run_session(
                    config, devices, output, progress=view.update, resume=bool(args.resume), overwrite=args.force,
                    live=live, anytime=anytime,
                )
    finally:
        if live is not None:
            live.close()
    summary = result.summary()
    if recognizer is not None and result.abort is None:
        name = str(result.cloud or output)
        if anytime is not None:
            from exploration.anytime import final_recognition

            result.recognition = final_recognition(
                recognizer, result.posteriors, result.cloud_points, result.geometry, result.vertices, name
            )
        else:
            result.recognition = recognise(recognizer, result.cloud_points, result.geometry, name=name)
            result.recognition.update(presses=result.completed, planned=result.vertices, stopped_early=False)
        summary = result.summary()
    view_file = Path(output) / "view.mcap"  # exploration.viewlog.VIEW_NAME
    summary["view"] = str(view_file) if view_file.is_file() else None
    if args.json:
        print(json.dumps(summary), flush=True)
    else:
        _print_summary(summary)
    if result.abort is not None:
        print(f"vtac explore: {result.abort}", file=sys.stderr, flush=True)
        return {"interrupted": EXIT_INTERRUPTED, "terminated": EXIT_TERMINATED}.get(result.abort.reason, 3)
    return 0


def run_replay(args: argparse.Namespace) -> int:
    from exploration.replaying import replay_session

    anytime = records = None
    if args.model:
        from exploration.anytime import AnytimeRecognizer, check_anytime_model, recorded_rule
        from exploration.recording_schema import RECOGNITION
        from exploration.sessiondir import read_recorded_session
        from recognition.model_io import load_model

        recognizer = load_model(args.model)
        check_anytime_model(recognizer, args.model)
        recorded = read_recorded_session(args.session)
        records = [r for log in recorded.logs for r in log.topic(RECOGNITION)]
        config = recorded.config
        if args.beta is not None:
            config = config.replace(press__beta=args.beta)
        anytime = AnytimeRecognizer(recognizer, config, recorded_rule(records))
    result = replay_session(args.session, args.output, overwrite=args.force, beta=args.beta, calibration=args.calibration,
                            anytime=anytime)
    if anytime is not None and records is not None:
        from exploration.anytime import compare_decisions, final_recognition

        same, what = compare_decisions(records, result.posteriors)
        result.recognition = final_recognition(
            anytime.recognizer, result.posteriors, result.cloud_points, result.geometry, result.vertices,
            str(result.cloud or args.session),
        )
        result.recognition.update(reproduced=same, recorded=what)
    summary = result.summary()
    if args.json:
        print(json.dumps(summary), flush=True)
    else:
        _print_summary(summary)
    status = _replay_status(result, args.session)
    if status == 0 and result.recognition is not None and result.recognition.get("reproduced") is False:
        print(f"vtac replay: error: the model's posterior differs from the recorded one (recorded: "
              f"{result.recognition['recorded']}); is {args.model} the model the session ran with?", file=sys.stderr, flush=True)
        return EXIT_DECISION_DIFFERS
    return status


def _replay_status(result, session: str) -> int:  # result: SessionResult
    """Exit code of a replay: 0 the whole plan, 2 a cloud cut short by damage, 3 an incomplete recording."""
    corrupt = [d for d in result.damage if d.kind == "corrupt"]
    # A session the anytime stop rule ended is whole: its decision was made, the rest of the grid not needed.
    if result.completed == result.vertices or (result.stopped_early and not result.damage):
        for damage in result.damage:
            print(f"vtac replay: warning: {damage}", file=sys.stderr, flush=True)
        return 0
    if result.cloud is None:
        cloud = f"no cloud written ({result.completed} of {result.vertices} vertices, no points)"
    else:
        cloud = f"the cloud {result.cloud} holds {result.completed} of {result.vertices} vertices"
    if corrupt:
        print(f"vtac replay: error: {corrupt[0]}; {cloud}", file=sys.stderr, flush=True)
        return EXIT_DAMAGED
    why = str(result.damage[0]) if result.damage else "the session was aborted"
    print(f"vtac replay: incomplete session: {why}; {cloud}; vtac explore --resume {session} continues it",
          file=sys.stderr, flush=True)  # fmt: skip
    return EXIT_INCOMPLETE
