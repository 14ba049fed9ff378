"""An exclusive, advisory lock on a directory, so two processes never write the same results."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from priorzoo.errors import UsageError

LOCK_FILE = ".lock"


class DirLock:
    """`with DirLock(dir, "bench"):` holds `dir/.lock`; a second holder is refused at once.

    The kernel drops the lock when the process dies (SIGKILL included): no stale locks."""

    def __init__(self, directory: Path, what: str) -> None:
        self.path, self.what = Path(directory) / LOCK_FILE, what

    def __enter__(self) -> DirLock:
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self.fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(self.fd)
            raise UsageError(f"another {self.what} (pid {holder}) is using '{self.path.parent}'; "
                             "wait for it or choose another --out") from None  # fmt: skip
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, str(os.getpid()).encode(), 0)
        return self

    def __exit__(self, *exc) -> None:
        fcntl.flock(self.fd, fcntl.LOCK_UN)
        os.close(self.fd)
