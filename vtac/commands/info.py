"""``vtac info``: what is in a cloud file (like ``pdal info``)."""

from __future__ import annotations

import argparse
import dataclasses
import json


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("info", help="summarise point-cloud files", description=__doc__)
    parser.add_argument("clouds", nargs="+", metavar="CLOUD", help=".pcd, .ply, .xyz, .txt or .npy file")
    parser.add_argument("--json", action="store_true", help="one JSON object per cloud and line")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from recognition.clouds import read_cloud, summarize

    for path in args.clouds:
        summary = summarize(read_cloud(path))
        if args.json:
            print(json.dumps(dataclasses.asdict(summary)), flush=True)
            continue
        def fmt(v: list[float]) -> str:
            return "[" + ", ".join(f"{x:.4f}" for x in v) + "]"
        print(f"{summary.path}")
        print(f"  points    {summary.points}  (dropped {summary.dropped} non-finite)")
        print(f"  min       {fmt(summary.bbox_min)} m")
        print(f"  max       {fmt(summary.bbox_max)} m")
        print(f"  extent    {fmt(summary.extent)} m")
        print(f"  centroid  {fmt(summary.centroid)} m", flush=True)
    return 0
