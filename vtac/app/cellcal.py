"""The simulated cell calibrated as a user calibrates a new cell: ``vtac calibrate table``, then ``vtac calibrate
camera``, into one cell calibration file; or that file loaded when an earlier run left it.

The demo runs this first, so that its sessions find the table and plan their grids through the calibrated camera,
never through the simulator's truth (which only scores the calibrations' errors here).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from calibration.cell import CellCalibration
from vtac import cli

SUMMARY_NAME = "cell-calibration.json"  # beside the cell file: what the procedures reported
FAILED_NAME = "cell-calibration.failed"  # beside it instead when a procedure failed: why


class CellCalibrationFailed(RuntimeError):
    """A calibration command failed; the message is its own."""


def _command(argv: list[str]) -> dict[str, Any]:
    """Run one ``vtac calibrate`` command as a user would (``--json``); its summary."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main([*argv, "--json"])
    if code != 0:
        raise CellCalibrationFailed((err.getvalue().strip().splitlines() or [f"vtac {' '.join(argv)} exited {code}"])[-1])
    summary: dict[str, Any] = json.loads(out.getvalue().strip().splitlines()[-1])
    return summary


def calibrate_cell(path: Path, *, places: int = 6, reuse: bool = True) -> dict[str, Any]:
    """The simulated cell's calibration at ``path``: loaded when an earlier run wrote it for this cell and skin
    (``reuse``), else measured (table, then camera). Returns the procedures' summaries, with ``"loaded"``."""
    summary_path = path.with_name(SUMMARY_NAME)
    if reuse and path.is_file() and summary_path.is_file():
        try:
            calibration = CellCalibration.load(path)
            summary = json.loads(summary_path.read_text())
        except (OSError, ValueError):
            calibration = None
        if calibration is not None and calibration.table is not None and calibration.camera is not None:
            return {**summary, "loaded": True, "seconds": 0.0}
    path.parent.mkdir(parents=True, exist_ok=True)
    summary_path.unlink(missing_ok=True)
    path.with_name(FAILED_NAME).unlink(missing_ok=True)
    started = time.monotonic()
    table = _command(["calibrate", "table", "-o", str(path), "--force"])
    camera = _command(["calibrate", "camera", "-o", str(path), "--places", str(places)])
    summary = {"table": table, "camera": camera, "file": str(path), "seconds": time.monotonic() - started}
    summary_path.write_text(json.dumps(summary, indent=2))
    return {**summary, "loaded": False}


class BackgroundCalibration:
    """:func:`calibrate_cell` in a process of its own (``python -m vtac.app.cellcal``), started at once so that it
    overlaps other work (it mostly waits on the simulated devices); :meth:`result` waits for it.

    Start it before any worker pool: a process forked while another is being spawned inherits the spawn's pipes."""

    def __init__(self, path: Path, *, places: int = 6, reuse: bool = True) -> None:
        self.path = Path(path)
        argv = [sys.executable, "-m", "vtac.app.cellcal", str(path), "--places", str(places)]
        self._process = subprocess.Popen(
            [*argv, *([] if reuse else ["--recalibrate"])], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )

    def result(self) -> dict[str, Any]:
        out, err = self._process.communicate()
        if self._process.returncode != 0:
            message = (err.strip().splitlines() or [f"exit {self._process.returncode}"])[-1]
            raise CellCalibrationFailed(f"the cell calibration failed: {message}")
        summary: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
        return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m vtac.app.cellcal", description=calibrate_cell.__doc__)
    parser.add_argument("path", type=Path, help="the cell calibration file")
    parser.add_argument("--places", type=int, default=6, help="ball places of the camera calibration (3 to 6)")
    parser.add_argument("--recalibrate", action="store_true", help="measure even if an earlier run's file is there")
    args = parser.parse_args(argv)
    try:
        summary = calibrate_cell(args.path, places=args.places, reuse=not args.recalibrate)
    except Exception as exc:  # one line for the parent, and the marker the sessions wait on
        args.path.parent.mkdir(parents=True, exist_ok=True)
        args.path.with_name(FAILED_NAME).write_text(f"{exc}\n")
        print(f"{exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
