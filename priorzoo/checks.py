"""Checks of user input made before any work starts: numeric ranges and path kinds.

Each failure is a UsageError whose one line names the bad value and what is accepted, which the
CLI prints with exit code 2. The CLI attaches the range checks to its options (`bounded`), so
they run while the command line is parsed, before any env, prior or file is touched.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import typer

from priorzoo.errors import UsageError, unknown

SEED_MAX = 2**32 - 1  # Meta-World and numpy seed with an unsigned 32-bit integer


def number(x: float) -> str:
    """4294967295 as such (not 4.29497e+09), 3e-4 as 0.0003."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e18 else f"{x:g}"


def accepted(low: float | None, high: float | None, above: bool = False, below: bool = False) -> str:
    if low is not None and high is not None:
        excluded = [number(b) for b, open_ in ((low, above), (high, below)) if open_]
        return f"{number(low)} to {number(high)}" + (f" (excluding {' and '.join(excluded)})" if excluded else "")
    if low is not None:
        return f"{'>' if above else '>='} {number(low)}"
    return f"{'<' if below else '<='} {number(high)}"


def check_range(name: str, value: float, low: float | None = None, high: float | None = None,
                above: bool = False, below: bool = False) -> None:  # fmt: skip
    """`name value` must lie in [low, high]; `above`/`below` exclude low/high; None: unbounded."""
    too_low = low is not None and (value <= low if above else value < low)
    too_high = high is not None and (value >= high if below else value > high)
    if too_low or too_high:
        raise UsageError(f"{name} {number(value)} is out of range; accepted: {accepted(low, high, above, below)}")


def check_seed(name: str, value: int) -> None:
    check_range(name, value, 0, SEED_MAX)


def bounded(low: float | None = None, high: float | None = None, above: bool = False,
            below: bool = False) -> Callable:  # fmt: skip
    """A typer option callback that applies `check_range` to the option's value (None passes)."""

    def callback(param: typer.CallbackParam, value):
        if value is not None:
            check_range(param.opts[0] if param.opts else param.name, value, low, high, above, below)
        return value

    return callback


def one_of(*choices: str) -> Callable:
    """A typer option callback that accepts only `choices` (None passes)."""

    def callback(param: typer.CallbackParam, value):
        if value is not None and value not in choices:
            raise unknown(param.opts[0] if param.opts else param.name, value, choices)
        return value

    return callback


SEED = bounded(0, SEED_MAX)  # the callback of every --seed option
POSITIVE = bounded(1)  # counts: frames, episodes, epochs, workers, ...
NON_NEGATIVE = bounded(0)


def creatable_dir(path: Path, what: str) -> Path:
    """Check, writing nothing, that `writable_dir` could make `path` (what a dry run checks)."""
    path = Path(path)
    if path.exists() and not path.is_dir():  # mkdir's own word for it, "File exists", misleads
        raise UsageError(f"cannot write to {what} '{path}': it is a file, not a directory")
    existing = next(p for p in (path, *path.parents) if p.exists())
    if not existing.is_dir():
        raise UsageError(f"cannot write to {what} '{path}': Not a directory ('{existing}' is a file)")
    return path


def writable_dir(path: Path, what: str) -> Path:
    """Create `path` if needed and check it is a directory this process can write to."""
    path = creatable_dir(path, what)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise UsageError(f"cannot write to {what} '{path}': {e.strerror}") from None
    return path


def existing_dir(path: Path, what: str) -> Path:
    path = Path(path)
    if not path.exists():
        raise UsageError(f"{what} '{path}' not found")
    if not path.is_dir():
        raise UsageError(f"{what} '{path}' is a file; expected a directory")
    return path


def existing_file(path: Path, what: str) -> Path:
    path = Path(path)
    if not path.exists():
        raise UsageError(f"{what} '{path}' not found")
    if not path.is_file():
        raise UsageError(f"{what} '{path}' is a directory; expected a file")
    return path


def writable_file(path: Path, what: str) -> Path:
    """A file this command will (re)write: not a directory, in a directory it can write to."""
    path = Path(path)
    if path.is_dir():
        raise UsageError(f"{what} '{path}' is a directory; expected a file name")
    writable_dir(path.parent, f"the directory of {what}")
    return path
