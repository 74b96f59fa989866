"""Fuzzing of the project's input files at scale: cloud, calibration, force-recording and model files.

Run by hand: ``.venv/bin/python bench/fuzz_files.py [--examples N] [--only cloud calibration model]``.
Runs the hypothesis tests of tests/*/test_*_file_fuzz.py with ``VTAC_FUZZ_EXAMPLES=N`` (default
10,000 per test; CI runs the same tests with 100), one pytest process per file, and prints per file
the examples run, the wall time, and whether a damaged file crashed a reader or was accepted.
Target: no failure in 10,000 examples per test.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

from _figures import figure

ROOT = Path(__file__).resolve().parent.parent
SUITES = {
    "cloud": "tests/recognition/test_cloud_file_fuzz.py",
    "calibration": "tests/calibration/test_calibration_file_fuzz.py",
    "model": "tests/recognition/test_model_file_fuzz.py",
}


def run(name: str, examples: int) -> tuple[bool, float, int, str]:
    env = dict(os.environ, VTAC_FUZZ_EXAMPLES=str(examples), PYTHONPATH=str(ROOT))
    started = time.perf_counter()
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--hypothesis-show-statistics", SUITES[name]],
        cwd=ROOT, env=env, capture_output=True, text=True,
    )
    elapsed = time.perf_counter() - started
    output = result.stdout + result.stderr
    # hypothesis' statistics, per test and phase: "- 10000 passing, 0 failing, and 0 invalid test cases"
    passing = sum(int(n) for n in re.findall(r"- (\d+) passing, \d+ failing", output))
    return result.returncode == 0, elapsed, passing, output


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=10_000, help="examples per hypothesis test (default 10000)")
    parser.add_argument("--only", nargs="+", choices=sorted(SUITES), help="fuzz only these file kinds")
    parser.add_argument("--verbose", action="store_true", help="print pytest's output and hypothesis' statistics")
    args = parser.parse_args(argv)
    failed = 0
    for name in args.only or list(SUITES):
        ok, elapsed, passing, output = run(name, args.examples)
        failed += not ok
        if args.verbose or not ok:
            print(output)
        state = "no failure" if ok else "FAILED (see above)"
        print(f"{name:<12} {passing:>7} passing examples in {elapsed:7.1f} s: {state}", flush=True)
        figure("fuzz_files", f"{name} files: passing examples ({args.examples} per test)", passing, "examples",
               target=f">= {args.examples} per test, no failure")
        figure("fuzz_files", f"{name} files: wall time", elapsed, "s")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
