"""``vtac demo``: see 15 objects with the simulated camera, then recognise one by touch alone."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from vtac import argtypes


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo",
        help="end-to-end demonstration on the simulated devices",
        description="Capture the visual dataset of the 15 built-in objects with the simulated camera, explore each "
        "a few times with the simulated arm and skin, train touch-bridge (the visual clouds explored virtually by the "
        "cell's skin; the demo's answer) and for the comparison tl-cmr-plus and the seed's CMR and TL-CMR, explore the "
        "chosen object once more live and recognise it, and write a report. "
        "Runs on the simulated devices through the real drivers and protocols.",
    )
    parser.add_argument("--object", default="random", metavar="NAME",
                        help="object to recognise live: a built-in name, 'random' (default) or 'all'")
    parser.add_argument("--quick", action="store_true", help="fewer views and touches, coarser grids (under a minute)")
    parser.add_argument("--seed", type=argtypes.seed, default=0, help="random seed (default 0)")
    parser.add_argument("--workers", type=argtypes.positive_int, default=None, metavar="N", help="processes (default: all cores)")
    parser.add_argument("-o", "--output", default=None, metavar="DIR",
                        help="report directory, new or empty (default ./vtac-demo/YYYYmmdd-HHMMSS)")
    parser.add_argument("--full-grid", action="store_true",
                        help="press the whole grid and recognise after it, as the seed does (default: stop as soon as "
                        "the answer reaches --stop-at)")
    parser.add_argument("--stop-at", type=argtypes.probability, default=0.8, metavar="P",
                        help="live sessions stop once the answer's top class reaches probability P (default 0.8)")
    parser.add_argument("--strategy", choices=("grid", "active"), default="active",
                        help="press order of the live sessions (default active: coarse to fine)")
    parser.add_argument("--arm", choices=("sim", "fri"), default="sim",
                        help="sim (default): the simulated arm reached in process; fri: behind the simulated KRC on "
                             "loopback UDP, through the FRI driver, as a real KUKA LWR-IV is reached")
    parser.add_argument("--recalibrate", action="store_true",
                        help="calibrate the cell (table, camera) again instead of loading an earlier run's calibration")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    parser.add_argument("--force", action="store_true",
                        help="write into a non-empty DIR, replacing its report files (never a recorded session)")
    parser.set_defaults(func=run)


class _Steps:
    """One progress bar per demo step on stderr; stopped while a live session shows its own view."""

    def __init__(self, enabled: bool) -> None:
        from rich.console import Console

        self.console = Console(stderr=True)
        self.enabled = enabled
        self._progress: Any = None
        self._tasks: dict[str, Any] = {}

    def __call__(self, description: str, done: int, total: int) -> None:
        if description.startswith("live:"):
            self.stop()
            if done < total:
                self.console.print(f"[bold]{description}[/bold] ({done + 1} of {total})")
            return
        if not self.enabled:
            if description not in self._tasks:
                self._tasks[description] = None
                self.console.print(description)
            return
        if self._progress is None:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(TextColumn("{task.description:<32}"), BarColumn(), MofNCompleteColumn(),
                                      TimeElapsedColumn(), console=self.console)
            self._progress.start()
        if description not in self._tasks:
            # steps that run side by side (the camera and the touches share the worker processes) get a bar each
            self._tasks[description] = self._progress.add_task(description, total=total)
        self._progress.update(self._tasks[description], completed=done, total=total)

    def stop(self) -> None:
        if self._progress is not None:
            self._progress.stop()
        self._progress = None
        self._tasks = {}


def run(args: argparse.Namespace) -> int:

    from pathlib import Path

    from exploration.view import LiveView
    from outputs import check_output_dir
    from vtac.app.demo import Demo
    from vtac.app.demo_types import MODELS, PRIMARY_MODEL, DemoSettings, resolve_objects
    from vtac.app.report import MODEL_TITLES, comparison_rows
    from vtac.cli import UsageError

    if args.workers is not None and args.workers < 1:
        raise UsageError("--workers must be >= 1")
    if args.output is None:
        import time

        output = Path("vtac-demo") / time.strftime("%Y%m%d-%H%M%S")
    else:
        output = Path(args.output)
    check_output_dir(output)
    if output.is_dir() and any(output.iterdir()):
        if not args.force:
            raise UsageError(f"{output}: directory is not empty; choose another -o DIR or remove it (or give --force)")
        # the demo records new sessions into DIR/sessions: a session is never replaced, not even with --force
        recorded = next(output.glob("sessions/**/session*.mcap"), None)
        if recorded is not None:
            raise UsageError(f"{output}: holds the recorded session {recorded}, which is never replaced; choose another -o DIR")
    objects = resolve_objects(args.object, args.seed)
    settings = DemoSettings.defaults(objects, output, quick=args.quick, seed=args.seed, workers=args.workers,
                                     stop_at=None if args.full_grid else args.stop_at, strategy=args.strategy,
                                     arm="fri" if args.arm == "fri" else "auto", recalibrate=args.recalibrate)
    steps = _Steps(enabled=sys.stderr.isatty() and not args.json)
    live_view = None if args.json else (lambda skin, beta: LiveView(skin, beta))

    def show(posterior: Any) -> None:
        """The answer's posterior after each press, one line on stderr."""
        if posterior.label is None:
            text = "nothing to recognise yet"
        else:
            text = f"{posterior.decision} p {posterior.confidence:.2f}, P(unknown) {posterior.unknown:.2f}"
        stop = "  -> stop" if posterior.decided else ""
        print(f"press {posterior.presses:>3}/{posterior.planned}: {text}{stop}", file=sys.stderr, flush=True)

    try:
        result = Demo(settings, step=steps, live_view=live_view, posterior=None if args.json else show).run()
    finally:
        steps.stop()
    if args.json:
        print((output / "summary.json").read_text(encoding="utf-8").strip())
        return 0
    out = sys.stdout
    for r in result.live:
        p = r.predictions[PRIMARY_MODEL]
        verdict = "correct" if p["label"] == r.truth else "wrong"
        others = ", ".join(f"{MODEL_TITLES[m]}: {r.predictions[m]['label']}" for m in MODELS if m != PRIMARY_MODEL)
        print(f"touched {r.truth:<14} recognised {p['label']:<14} (score {p['score']:.3f}, {verdict}; {PRIMARY_MODEL})"
              f"   {others}", file=out)
        if r.presses is not None and r.posteriors:
            saved = r.robot_seconds_saved
            when = f"stopped early, {saved:.0f} s of robot time saved" if saved is not None else "full grid"
            confidence, unknown = p.get("confidence"), p.get("unknown")
            print(f"        {r.presses} of {r.vertices} presses ({when})"
                  + ("" if confidence is None else f", p {confidence:.2f}")
                  + ("" if unknown is None else f", P(unknown) {unknown:.2f}"), file=out)
    print("", file=out)
    for row in comparison_rows(result):
        ours_text = "-" if row.ours is None else f"{100 * row.ours:5.1f} %"
        ci_text = "" if row.ci95 is None else f" [{100 * row.ci95[0]:.1f}-{100 * row.ci95[1]:.1f}]"
        seed_text = "" if row.seed is None else f"   (seed {100 * row.seed:.1f} %)"
        print(f"{row.what:<58} {ours_text}{ci_text}{seed_text}", file=out)
    print(f"\nreport: {result.report} and {output / 'summary.html'}  ({result.timings['total']:.0f} s)", file=out)

    return 0
