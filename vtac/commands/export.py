"""``vtac export``: a session's standard messages (ROS 2 / Foxglove / Rerun) from its raw recording."""

from __future__ import annotations

import argparse
import json
import sys

EXIT_DAMAGED = 2  # a session file is corrupt: the export holds the vertices verified before it
EXIT_INCOMPLETE = 3  # the recording stops before the plan's end (aborted, or cut by a crash)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export",
        help="write a session's view.mcap (point clouds, transforms, wrench, skin forces) for Foxglove, ROS 2, Rerun",
        description="Build the standard-message MCAP file of a session from its raw streams, as sessions of this "
        "version write it at their end (docs/visualization.md): for sessions recorded before, or to another place.",
        epilog="Exit status: 0 the whole plan exported; 2 a session file is corrupt and the export holds the vertices "
        "verified before the damage; 3 the recording stops early (aborted, or cut by a crash).",
    )
    parser.add_argument("session", metavar="SESSION", help="session directory or its session.mcap")
    parser.add_argument("-o", "--output", metavar="FILE.mcap", required=True, help="MCAP file to write")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    parser.add_argument("--force", action="store_true", help="replace FILE.mcap if it exists")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from vtac.cli import UsageError

    if not args.output.endswith(".mcap"):
        raise UsageError(f"{args.output}: the output is an MCAP file; name it FILE.mcap")
    from exploration.viewlog import write_view

    result = write_view(args.session, args.output, overwrite=args.force)
    summary = {
        "view": str(result.path),
        "completed": result.completed,
        "vertices": result.planned,
        "messages": result.messages,
        "damage": [str(d) for d in result.damage],
    }
    if args.json:
        print(json.dumps(summary), flush=True)
    else:
        print(f"{result.path}: {result.messages} messages, {result.completed} of {result.planned} vertices", flush=True)
    if result.completed == result.planned:
        for damage in result.damage:
            print(f"vtac export: warning: {damage}", file=sys.stderr, flush=True)
        return 0
    stopped = f"exported {result.completed} of {result.planned} vertices to {result.path}"
    corrupt = [d for d in result.damage if d.kind == "corrupt"]
    if corrupt:
        print(f"vtac export: error: {corrupt[0]}; {stopped}", file=sys.stderr, flush=True)
        return EXIT_DAMAGED
    why = f"stopped at {result.damage[0]}" if result.damage else "the session was aborted"
    print(f"vtac export: incomplete session: {why}; {stopped}", file=sys.stderr, flush=True)
    return EXIT_INCOMPLETE
