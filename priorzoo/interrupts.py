"""SIGINT and SIGTERM as a request to stop cleanly: the first one asks, a second one quits at once;
and the mark of the CLI commands whose work an interrupt does not lose."""

from __future__ import annotations

import functools
import signal
import sys
from typing import Callable, ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")


# SIGTERM too: what `kill PID`, a scheduler or a container's stop sends; a bench's workers get
# no signal of their own from it, and without a handler they would train on as orphans
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """`with StopRequest(note) as stop:` ... `if stop.asked:` stop where it is safe to. The first
    SIGINT or SIGTERM only sets `asked` (and prints `note`); a second raises KeyboardInterrupt at
    once.

    The handlers are installed whatever disposition the process inherited: a non-interactive
    shell starts its background jobs with SIGINT ignored, and `kill -INT PID` must still stop them
    cleanly. The previous handlers are back on exit. Main thread only (as `signal.signal` is)."""

    def __init__(self, note: str | None = None) -> None:
        self.note, self.asked = note, False

    def __enter__(self) -> StopRequest:
        self._old = {s: signal.signal(s, self._on_signal) for s in STOP_SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)

    def _on_signal(self, signum, frame) -> None:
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
