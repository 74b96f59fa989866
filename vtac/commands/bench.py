"""``vtac bench``: run the project's benchmarks (a source checkout's ``bench/``) and print one table."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("bench", help="run every benchmark and print one table of figures and ratios",
                                   description=__doc__)
    parser.add_argument("--only", nargs="+", metavar="NAME", help="run only these benchmarks")
    parser.add_argument("--verbose", action="store_true", help="print every benchmark's own output")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from vtac.cli import UsageError

    runner = Path(__file__).resolve().parents[2] / "bench" / "run_all.py"
    if not runner.is_file():
        raise UsageError(f"{runner}: the benchmarks ship with the source checkout, not with an installed package")
    argv = [sys.executable, str(runner)]
    if args.only:
        argv += ["--only", *args.only]
    if args.verbose:
        argv.append("--verbose")
    return subprocess.call(argv)
