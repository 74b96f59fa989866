"""Run every benchmark of the project and print one table of the measured figures and ratios.

Run by hand (``make bench`` or ``vtac bench``): ``.venv/bin/python bench/run_all.py [--only NAME ...] [--verbose]``.
Each benchmark script runs in its own process with its default, quick settings;
figures it records through :func:`_figures.figure` are collected into the table.
Timings depend on the machine's load: the table prints the 1-minute load average
beside each benchmark.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: script -> extra arguments (the quick variant of each benchmark)
BENCHMARKS: dict[str, list[str]] = {
    "skin_decode": [],
    "arm": [],
    "camera": [],
    "descriptors": [],
    "recognition": [],
    "exploration": [],
    "calibration": [],
    "fuzz_files": ["--examples", "200"],
    "scale": ["--quick"],
}


def run(name: str, args: list[str], figures: Path, verbose: bool, timeout: float) -> tuple[int, float, float, str]:
    env = dict(os.environ, VTAC_BENCH_FIGURES=str(figures))
    load = os.getloadavg()[0]
    started = time.perf_counter()
    try:
        result = subprocess.run([sys.executable, str(HERE / f"{name}.py"), *args], env=env, capture_output=True, text=True,
                                timeout=timeout)
        code, output = result.returncode, result.stdout + result.stderr
    except subprocess.TimeoutExpired as exc:
        code, output = -1, f"timed out after {timeout:.0f} s\n{exc.stdout or ''}"
    if verbose or code != 0:
        print(f"--- {name} (exit {code})\n{output}", flush=True)
    return code, time.perf_counter() - started, load, output


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), help="run only these benchmarks")
    parser.add_argument("--verbose", action="store_true", help="print every benchmark's own output")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per benchmark (default 900)")
    args = parser.parse_args(argv)
    names = args.only or list(BENCHMARKS)
    rows: list[dict] = []
    status: dict[str, tuple[int, float, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            figures = Path(tmp) / f"{name}.jsonl"
            print(f"running {name} ...", file=sys.stderr, flush=True)
            code, elapsed, load, _ = run(name, BENCHMARKS[name], figures, args.verbose, args.timeout)
            status[name] = (code, elapsed, load)
            if figures.exists():
                rows += [json.loads(line) for line in figures.read_text().splitlines() if line.strip()]
    header = f"{'benchmark':<12} {'figure':<70} {'measured':>22} {'target':>12} {'measured / reference':>30}"
    print(header)
    print("-" * len(header))
    for row in rows:
        value = row["value"]
        measured = f"{value:,.0f} {row['unit']}" if abs(value) >= 1000 else f"{value:.3g} {row['unit']}"
        ratio = ""
        if row["reference"]:
            ratio = f"{row['value'] / row['reference']:.3g} x {row['reference_name']}"
        print(f"{row['benchmark']:<12} {row['name'][:70]:<70} {measured:>22} {row['target']:>12} {ratio:>30}")
    print()
    failed = 0
    for name, (code, elapsed, load) in status.items():
        state = "ok" if code == 0 else f"FAILED (exit {code})"
        failed += code != 0
        print(f"{name:<12} {state:<18} {elapsed:7.1f} s   load average {load:.1f} at start")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
