"""What a running bench shows: a live table on a terminal, plain lines otherwise.

    task          variant   done  running  queued  success  frames/s  ETA
    drawer-open   FAC       1     1        0       45%      310       2m10s

Progress is read from the run directories, not sent by the workers: each poll looks at a run's
replay/ folder (one file per finished episode, written as soon as the episode ends) and at its
eval.csv (rewritten at every evaluation). Files need no channel between processes, so this works
the same for the local pool and for Ray workers on other machines (which share --out anyway),
keeps working when a worker dies, and needs no hook in the trainer. A run resumed after a kill
rewrites the episode files since its last checkpoint, so until it passes them it shows the frame
it had reached, not the one it is redoing; the evaluations it already had when the bench started
(a resumed run, or one continued from a shorter run) are not printed again.

Plain lines (stdout not a terminal, e.g. CI logs): one per evaluation of any run, and the
executor's line for each finished run; nothing is redrawn, so the log reads top to bottom.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from priorzoo.bench.suite import RunSpec
from priorzoo.replay import Replay
from priorzoo.rundir import EVAL_CSV, REPLAY
from priorzoo.tasks import get_task

POLL_S = 1.0  # how often the executors poll the run directories (and the table is redrawn)
STATES = ("done", "running", "queued")


@dataclass
class RunView:
    """What the bench knows of one run, from its directory."""

    run: RunSpec
    directory: Path
    state: str = "queued"  # queued, running, done, failed
    episodes: int = 0  # episode files on disk
    shown: int = -1  # the last evaluation's frame already reported (or there when the bench started)
    success: float | None = None  # its latest evaluation's success rate
    fps: float | None = None  # frames per second since this bench first saw it progress
    _stamps: tuple = ()  # (eval.csv, replay/) modification times when last polled
    _first: tuple[float, int] | None = None  # (time, frame) when first seen progressing
    _horizon: int = field(default=0, repr=False)

    def __post_init__(self) -> None:
        self._horizon = get_task(self.run.task).horizon  # every episode runs the full horizon
        self.episodes = self._count_episodes()
        self._stamps = self._mtimes()
        self._new_evaluations()  # those already on disk are not new

    def _new_evaluations(self) -> list[dict]:
        try:
            with open(self.directory / EVAL_CSV, newline="") as f:
                rows = list(csv.DictReader(f))
        except FileNotFoundError:
            return []
        new = [r for r in rows if int(r["frame"]) > self.shown]
        if rows:
            self.success, self.shown = float(rows[-1]["success_rate"]), max(self.shown, int(rows[-1]["frame"]))
        return new

    @property
    def frame(self) -> int:
        return min(self.episodes * self._horizon, self.run.config.frames)

    @property
    def remaining_s(self) -> float | None:
        return (self.run.config.frames - self.frame) / self.fps if self.fps else None

    def _mtimes(self) -> tuple:
        return tuple(p.stat().st_mtime_ns if p.exists() else None
                     for p in (self.directory / EVAL_CSV, self.directory / REPLAY))  # fmt: skip

    def _count_episodes(self) -> int:
        n = self.episodes  # files are named by episode index and never deleted: probe forward
        while Replay.episode_path(self.directory / REPLAY, n).exists():
            n += 1
        return n

    def poll(self, now: float) -> list[dict]:
        """Refresh from the directory; returns the evaluation rows that are new since the last poll."""
        stamps = self._mtimes()
        if stamps == self._stamps:
            return []
        self._stamps = stamps
        if self.state == "queued":
            self.state = "running"
        self.episodes = self._count_episodes()
        if self._first is None:
            self._first = (now, self.frame)
        elif now > self._first[0] and self.frame > self._first[1]:
            self.fps = (self.frame - self._first[1]) / (now - self._first[0])
        return self._new_evaluations()


def duration(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    s = int(round(seconds))
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"


class BenchMonitor:
    """`with BenchMonitor(runs, root, live, log) as m:` then `m.poll()` every POLL_S seconds,
    `m.finished(run, ok)` when a run ends and `m.log(text)` for any other line."""

    def __init__(self, runs: list[RunSpec], root: Path, live: bool, log: Callable[[str], None] = print,
                 clock: Callable[[], float] = time.monotonic) -> None:  # fmt: skip
        self.views = {r.label: RunView(r, r.directory(root)) for r in runs}
        self.live, self._log, self.clock = live, log, clock
        self._display = None

    def __enter__(self) -> BenchMonitor:
        if self.live:
            from rich.live import Live

            self._display = Live(self.table(), refresh_per_second=2, transient=False)
            self._display.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._display is not None:
            self._display.update(self.table())
            self._display.stop()
            self._display = None

    def log(self, text: str) -> None:
        if self._display is not None:  # above the table, which stays at the bottom
            self._display.console.print(text, markup=False, highlight=False)
        else:
            self._log(text)

    def poll(self) -> None:
        for view in self.views.values():
            if view.state in ("queued", "running"):
                self._refresh(view)
        if self._display is not None:
            self._display.update(self.table())

    def finished(self, run: RunSpec, ok: bool) -> None:
        view = self.views[run.label]
        self._refresh(view)  # its last evaluations, before the executor's line for it
        view.state = "done" if ok else "failed"

    def _refresh(self, view: RunView) -> None:
        for row in view.poll(self.clock()):
            if not self.live:
                self.log(eval_line(view, row))

    def rows(self) -> list[dict]:
        """One row per task and variant, in the bench's order."""
        groups: dict[tuple[str, str], list[RunView]] = {}
        for view in self.views.values():
            groups.setdefault((view.run.task, view.run.variant), []).append(view)
        out = []
        for (task, variant), views in groups.items():
            counts = {s: sum(v.state == s for v in views) for s in (*STATES, "failed")}
            scores = [v.success for v in views if v.success is not None]
            running = [v for v in views if v.state == "running"]
            eta = [v.remaining_s for v in running]
            out.append({"task": task, "variant": variant, **counts,
                        "success": sum(scores) / len(scores) if scores else None,
                        "fps": sum(v.fps or 0.0 for v in running) or None,
                        "eta": max(eta) if eta and None not in eta and not counts["queued"] else None})  # fmt: skip
        return out

    def eta(self) -> float | None:
        """Frames left in every unfinished run at the current total throughput."""
        left = sum(v.run.config.frames - v.frame for v in self.views.values() if v.state in ("queued", "running"))
        fps = sum(v.fps or 0.0 for v in self.views.values() if v.state == "running")
        return left / fps if fps and left else (0.0 if not left else None)

    def table(self):
        from rich.table import Table

        rows = self.rows()
        total = {s: sum(r[s] for r in rows) for s in (*STATES, "failed")}
        failed = f", {total['failed']} failed" if total["failed"] else ""
        title = (f"{total['done']}/{len(self.views)} runs done, {total['running']} running, {total['queued']} queued"
                 f"{failed}; ETA {duration(self.eta())}")  # fmt: skip
        table = Table(title=title, title_justify="left")
        for name in ("task", "variant", "done", "running", "queued", "success", "frames/s", "ETA"):
            table.add_column(name, justify="left" if name in ("task", "variant") else "right")
        for r in rows:
            done = f"{r['done']}" + (f" (+{r['failed']} failed)" if r["failed"] else "")
            table.add_row(r["task"], r["variant"], done, str(r["running"]), str(r["queued"]),
                          "-" if r["success"] is None else f"{r['success']:.0%}",
                          "-" if r["fps"] is None else f"{r['fps']:.0f}", duration(r["eta"]))  # fmt: skip
        return table


def eval_line(view: RunView, row: dict) -> str:
    frames = view.run.config.frames
    return (f"[{view.run.label}] frame {row['frame']}/{frames}  success {float(row['success_rate']):.0%}  "
            f"return {float(row['return']):.1f}")  # fmt: skip
