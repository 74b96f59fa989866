"""argparse types of the numeric options: each checks its range, so a bad value is refused before any work.

A refused value becomes argparse's one-line error, ``vtac CMD: error: argument --rate: must be in
1..2000 Hz, got '-5'``. Floats must be finite: ``nan`` and ``inf`` parse as floats but are never a
valid length, force or rate. Importing this module imports no numerical library (the parser is built
on every invocation).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def _bounds(low: float | None, high: float | None, above: float | None, unit: str) -> str:
    suffix = f" {unit}" if unit else ""
    if low is not None and high is not None:
        return f"in {low:g}..{high:g}{suffix}"
    if above is not None:
        return f"> {above:g}{suffix}" + ("" if high is None else f" and <= {high:g}{suffix}")
    if low is not None:
        return f">= {low:g}{suffix}"
    return f"<= {high:g}{suffix}"


def integer(low: int | None = None, high: int | None = None, unit: str = "") -> Callable[[str], int]:
    """An integer in ``low..high`` (either bound optional)."""

    def parse(text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if (low is not None and value < low) or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be {_bounds(low, high, None, unit)}, got {text!r}")
        return value

    parse.__name__ = "integer"
    return parse


def number(
    low: float | None = None, high: float | None = None, *, above: float | None = None, unit: str = ""
) -> Callable[[str], float]:
    """A finite float, at least ``low`` (or strictly ``above``) and at most ``high`` (bounds optional)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if (low is not None and value < low) or (above is not None and value <= above) or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be {_bounds(low, high, above, unit)}, got {text!r}")
        return value

    parse.__name__ = "number"
    return parse


#: a random seed: numpy's generators take any non-negative integer
seed = integer(0)
#: a count of things (views, frames, workers, trials): at least one
positive_int = integer(1)
#: a finite coordinate or offset, any sign (metres unless the option says otherwise)
finite = number()
#: a finite length, force, duration or factor that must be greater than zero
positive = number(above=0.0)
#: a finite quantity that may be zero (durations, noise levels)
non_negative = number(0.0)
#: a probability a decision must reach: greater than zero, at most one
probability = number(above=0.0, high=1.0)
