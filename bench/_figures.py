"""One measured figure per call: printed for the reader, and collected by ``bench/run_all.py``.

When ``VTAC_BENCH_FIGURES`` names a file, every figure is appended to it as one
JSON line, so the runner can print one table of all benchmarks.
"""

from __future__ import annotations

import json
import os


def figure(benchmark: str, name: str, value: float, unit: str, *, target: str = "", reference: float | None = None,
           reference_name: str = "") -> None:
    """Record a measured ``value`` (``unit``), with an optional target text and a same-run reference value."""
    record = {"benchmark": benchmark, "name": name, "value": float(value), "unit": unit, "target": target,
              "reference": None if reference is None else float(reference), "reference_name": reference_name}
    path = os.environ.get("VTAC_BENCH_FIGURES")
    if path:
        with open(path, "a", encoding="utf-8") as handle:
            handle.write(json.dumps(record) + "\n")
