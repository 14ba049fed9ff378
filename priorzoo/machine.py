"""What this process may use of the machine."""

from __future__ import annotations

import os


def usable_cpus() -> int:
    """CPU cores this process may run on: its affinity mask (taskset, a cluster's cgroup pinning),
    which os.cpu_count ignores, so two benches pinned to one core each do not both size their
    thread pools for the whole machine."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # macOS and Windows have no affinity mask
        return os.cpu_count() or 1
