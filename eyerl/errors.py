"""Expected errors end a command with one clear line and exit status 2; tracebacks on request.

Bad input (a missing or corrupt file, an argument out of range, a run directory in use),
missing weights and a CUDA preset without CUDA are *expected*: the user can fix them, and a
30-line traceback only hides the one line that says how. :func:`run_cli` runs a command and
prints such an error as ``eyerl: error: <what is wrong> (hint: <what to do>)``. Anything else
is a bug and keeps its traceback. ``--debug`` on the command line, or ``EYERL_DEBUG=1``, shows
the traceback of expected errors too. The ``eyerl`` CLI and every recipe share this handler.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import TypeVar

__all__ = [
    "EXPECTED_ERRORS",
    "HANDLED",
    "UsageError",
    "debug_requested",
    "describe",
    "report",
    "run_cli",
]

T = TypeVar("T")

EXIT_USAGE = 2


class UsageError(ValueError):
    """Bad input the user can fix. The message names the file or argument and what is wrong;
    ``hint`` says what to do about it."""

    def __init__(self, message: str, hint: str | None = None) -> None:
        super().__init__(message)
        self.hint = hint


# ValueError covers DatasetError, PanoramaError and the configs' own checks; OSError covers
# missing files (FileNotFoundError, BackboneWeightsError), permissions and a busy port.
EXPECTED_ERRORS = (ValueError, OSError)
HANDLED = (ValueError, OSError, KeyboardInterrupt)  # what report() turns into one line


def debug_requested(argv: list[str]) -> bool:
    """True when ``--debug`` is in ``argv`` (it is removed from it) or EYERL_DEBUG=1 is set."""
    found = "--debug" in argv
    while "--debug" in argv:
        argv.remove("--debug")
    return found or os.environ.get("EYERL_DEBUG", "") not in ("", "0")


def describe(error: BaseException) -> str:
    """One line: the error's message (its first line, without the class name) and its hint."""
    lines = str(error).strip().splitlines()
    message = lines[0] if lines else type(error).__name__
    if isinstance(error, OSError) and error.filename and str(error.filename) not in message:
        message = f"{error.filename}: {error.strerror or message}"
    hint = getattr(error, "hint", None)
    return f"{message} (hint: {hint})" if hint else message


def run_cli(command: Callable[[], T], argv: list[str] | None = None, prog: str = "eyerl") -> T:
    """Run ``command()`` (which parses ``sys.argv``, or ``argv``, itself) under the shared handler.

    ``--debug`` is taken out of the arguments first. An expected error prints one line on
    stderr and exits with status 2; Ctrl-C exits with 130 and one line.
    """
    debug = debug_requested(sys.argv if argv is None else argv)
    try:
        return command()
    except HANDLED as error:
        raise SystemExit(report(error, debug=debug, prog=prog)) from None


def report(error: BaseException, *, debug: bool, prog: str = "eyerl") -> int:
    """Print an expected error as one line on stderr and return its exit status (2; 130 for
    Ctrl-C). Re-raises it when ``debug`` is set or it is not an expected error."""
    if debug or not isinstance(error, HANDLED):
        raise error
    if isinstance(error, KeyboardInterrupt):
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    print(f"{prog}: error: {describe(error)} [--debug shows the traceback]", file=sys.stderr)
    return EXIT_USAGE
