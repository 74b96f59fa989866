"""Terminal view of a running session: a progress bar over vertices and the skin's live 6 x 6 force map.

Rendered with :mod:`rich` on stderr, refreshed a few times a second from ``skin.latest()``
(the view never waits on the skin). Disabled when stderr is not a terminal.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from drivers.skin.base import N_COLS, N_ROWS, Skin
from exploration.sessiondir import Progress

_SHADES = " .:-=+*#%@"


class LiveView:
    """Progress and skin heatmap; use as a context manager and pass :meth:`update` as the progress callback.

    Parameters
    ----------
    skin
        The session's skin (read with ``latest()``).
    beta
        Contact threshold (N): modules at or above it are highlighted.
    enabled
        False: every method does nothing (``--json``, no terminal).
    full_scale
        Force norm (N) shown as the darkest shade.
    """

    def __init__(self, skin: Skin, beta: float, enabled: bool | None = None, full_scale: float = 4.0) -> None:
        self.skin = skin
        self.beta = beta
        self.full_scale = full_scale
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._live: Any = None
        self._progress: Any = None
        self._task: Any = None
        self._last = Progress(0, 0, None, 0, 0)

    def __enter__(self) -> LiveView:
        if not self.enabled:
            return self
        from rich.console import Console
        from rich.live import Live
        from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
        from rich.progress import Progress as RichProgress

        console = Console(stderr=True)
        self._progress = RichProgress(
            TextColumn("vertices"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[contacts]} contacts"),
            TimeElapsedColumn(),
            console=console,
        )
        self._task = self._progress.add_task("explore", total=None, contacts=0)
        self._live = Live(self, console=console, refresh_per_second=6, transient=False)
        self._live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.__exit__(*exc)
            self._live = None

    def update(self, progress: Progress) -> None:
        self._last = progress
        if self._progress is not None:
            self._progress.update(self._task, total=progress.total, completed=progress.done, contacts=progress.total_contacts)

    def heatmap(self) -> str:
        """The latest frame's force norms as 6 rows of shaded cells (``[x]`` marks a module >= beta)."""
        frame = self.skin.latest()
        if frame is None or frame.forces is None:
            return "skin: no frame yet"
        norms = np.linalg.norm(np.asarray(frame.forces), axis=1).reshape(N_ROWS, N_COLS)
        lines = [f"skin  frame {frame.sequence}  max {norms.max():.2f} N  sum {norms.sum():.1f} N"]
        for row in norms:
            cells = []
            for value in row:
                shade = _SHADES[min(int(value / self.full_scale * (len(_SHADES) - 1)), len(_SHADES) - 1)]
                cells.append(f"[{shade}]" if value >= self.beta else f" {shade} ")
            lines.append("  " + "".join(cells))
        return "\n".join(lines)

    def __rich__(self) -> Any:
        from rich.console import Group
        from rich.text import Text

        return Group(self._progress, Text(self.heatmap()))
