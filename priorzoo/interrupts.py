"""SIGINT as a request to stop cleanly: the first one asks, a second one quits at once; and the
mark of the CLI commands whose work an interrupt does not lose."""

from __future__ import annotations

import functools
import signal
import sys
from typing import Callable, ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")


class Sigint:
    """`with Sigint(note) as sigint:` ... `if sigint.asked:` stop where it is safe to. The first
    SIGINT only sets `asked` (and prints `note`); a second raises KeyboardInterrupt at once.

    The handler is installed whatever SIGINT disposition the process inherited: a non-interactive
    shell starts its background jobs with SIGINT ignored, and `kill -INT PID` must still stop them
    cleanly. The previous handler is back on exit. Main thread only (as `signal.signal` is)."""

    def __init__(self, note: str | None = None) -> None:
        self.note, self.asked = note, False

    def __enter__(self) -> Sigint:
        self._old = signal.signal(signal.SIGINT, self._on_sigint)
        return self

    def __exit__(self, *exc) -> None:
        signal.signal(signal.SIGINT, self._old)

    def _on_sigint(self, signum, frame) -> None:
        if self.asked:
            raise KeyboardInterrupt
        self.asked = True
        if self.note:
            print(f"\n{self.note}", file=sys.stderr)


class Resumable(Exception):
    """Ctrl-C stopped a command that checkpoints as it goes: re-running it resumes."""


def resumable(command: Callable[P, R]) -> Callable[P, R]:
    """Marks a CLI command whose work survives Ctrl-C (it checkpoints, or writes rows as they come),
    so that its interrupt tells the user to re-run it, where a command that keeps nothing says only
    that it was interrupted. The signature is kept for typer (functools.wraps)."""

    @functools.wraps(command)
    def run(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return command(*args, **kwargs)
        except KeyboardInterrupt as e:
            raise Resumable from e

    return run
