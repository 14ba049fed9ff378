"""The one exception type for mistakes a user can make; the CLI prints it as one line, exit code 2."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class UsageError(Exception):
    """Bad input from the user: carries a one-line message, never a traceback."""


def unknown(what: str, value: str, accepted: Iterable[str]) -> UsageError:
    """`unknown task 'drawer-opn' (did you mean 'drawer-open'?); accepted: ...`"""
    accepted = sorted(accepted)
    close = difflib.get_close_matches(value, accepted, n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    shown = ", ".join(accepted) if len(accepted) <= 12 else ", ".join(accepted[:12]) + ", ..."
    return UsageError(f"unknown {what} '{value}'{hint}; accepted: {shown}")
