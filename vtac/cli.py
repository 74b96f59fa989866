"""Entry point of the ``vtac`` command.

Every project error reaches :func:`main` and becomes one line on stderr and exit
code 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import pkgutil
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

import vtac.commands
from calibration.errors import CalibrationError
from drivers.errors import DeviceError
from exploration.errors import ExplorationError
from recognition.errors import RecognitionError, RecognitionWarning
from vtac import __version__

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """Bad command-line input that argparse itself cannot detect."""


def _project_errors() -> tuple[type[BaseException], ...]:
    return (UsageError, DeviceError, CalibrationError, ExplorationError, RecognitionError)


def _handled_errors() -> tuple[type[BaseException], ...]:
    # OSError: missing files, permissions, busy ports: input problems, not bugs.
    return (*_project_errors(), OSError)


def os_error_message(exc: OSError) -> str:
    """``PATH: what is wrong`` for an operating-system error, without Python's ``[Errno N]`` wording."""
    if not exc.strerror:
        return str(exc)
    reason = exc.strerror[:1].lower() + exc.strerror[1:]
    if exc.filename is None:
        return reason
    path = Path(exc.filename)
    if exc.errno == errno.ENOTDIR:
        # A component of the path exists as a file: name it, that is what the user has to move.
        blocker = next((p for p in reversed(path.parents) if p.exists() and not p.is_dir()), None)
        if blocker is not None:
            reason = f"{blocker} is a file, not a directory"
    elif exc.errno == errno.EEXIST and path.exists() and not path.is_dir():
        reason = "exists as a file where a directory is needed"
    elif exc.errno == errno.EISDIR:
        reason = "is a directory, not a file"
    target = f" -> {exc.filename2}" if exc.filename2 is not None else ""
    return f"{exc.filename}{target}: {reason}"


class OneLineErrorParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line, like every other error of ``vtac`` (subcommands inherit it)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="vtac",
        description="Recognise objects by touch after having only seen them (visuo-tactile cross-modal recognition).",
    )
    parser.add_argument("--version", action="version", version=f"vtac {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_info in sorted(pkgutil.iter_modules(vtac.commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"vtac.commands.{module_info.name}")
        module.register(subparsers)
    return parser


def _show_project_warnings(command: str) -> None:
    """Inside ``warnings.catch_warnings()``: every project warning becomes one line ``vtac CMD: warning: ...``."""
    default = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):  # type: ignore[no-untyped-def]
        if issubclass(category, RecognitionWarning):
            print(f"vtac {command}: warning: {message}", file=sys.stderr, flush=True)
        else:
            default(message, category, filename, lineno, file, line)

    warnings.simplefilter("always", RecognitionWarning)  # each event once, even if the same text came before
    warnings.showwarning = show


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        if exc.code == EXIT_USAGE:  # a refused argument, already reported on one line
            return EXIT_USAGE
        raise  # --help and --version
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        with warnings.catch_warnings():
            _show_project_warnings(args.command)
            return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("vtac: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except MemoryError as exc:
        if args.debug:
            raise
        detail = f" ({str(exc).strip()})" if str(exc).strip() else ""
        print(f"vtac {args.command}: error: out of memory{detail}; the input is too big for this machine's memory "
              "(clouds: lower --max-points)", file=sys.stderr)  # fmt: skip
        return EXIT_USAGE
    except _handled_errors() as exc:
        if args.debug:
            raise
        text = os_error_message(exc) if isinstance(exc, OSError) else str(exc)
        message = text.strip().splitlines()[0] if text.strip() else type(exc).__name__
        print(f"vtac {args.command}: error: {message}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
