"""The one exception type for mistakes a user can make; the CLI prints it as one line, exit code 2."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class UsageError(Exception):
    """Bad input from the user: carries a one-line message, never a traceback."""


def unknown(what: str, value: str, accepted: Iterable[str], where: str = "", listed_by: str = "") -> UsageError:
    """`unknown task 'drawer-opn' (did you mean 'drawer-open'?); accepted: ...`; with `where`:
    `unknown variant 'fac' of suite 'fig3' (did you mean 'FAC'?); accepted: ...`. Every accepted
    name is shown, unless a long list has a command that prints it (`listed_by`)."""
    accepted = sorted(accepted)
    by_lower = {a.lower(): a for a in accepted}  # 'fac' finds 'FAC'
    close = difflib.get_close_matches(value.lower(), list(by_lower), n=1)
    hint = f" (did you mean '{by_lower[close[0]]}'?)" if close else ""
    shown = ", ".join(accepted)
    if listed_by and len(accepted) > 12:
        shown = f"{', '.join(accepted[:12])}, ... ({len(accepted)} in all: `{listed_by}`)"
    return UsageError(f"unknown {what} '{value}'{' ' + where if where else ''}{hint}; accepted: {shown}")
