"""The results store: one directory per run, and a table derived from them.

    OUT/runs/<suite>/<task>/<variant>/seed<S>-<run_id>/   config.json, eval.csv, ..., run.json
    OUT/results.csv                                        one row per evaluation of every run

`results.csv` is rebuilt from the run directories (atomically) when a bench starts, after each
run finishes and at the end, never appended to: a killed bench cannot leave it half-written or
count a row twice, and re-running the bench only adds what is new. A directory of an older
configuration of one of the bench's runs (same suite, task, variant, seed; another run_id, e.g.
after another --prior) stays on disk but is left out of the table. One bench process holds
OUT/.lock at a time (priorzoo.locks), and each trainer holds its run directory's.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from priorzoo.bench.suite import RunSpec, run_directory
from priorzoo.checkpoint import checkpoints_change
from priorzoo.errors import UsageError
from priorzoo.files import atomic_write
from priorzoo.locks import LOCK_FILE
from priorzoo.priors.set import checkpoint_weights
from priorzoo.rundir import CHECKPOINT, CONFIG, EVAL_CSV, REPLAY, TRAIN_CSV, checkpoint_counters

RESULT_COLUMNS = ["suite", "task", "variant", "seed", "frame", "success_rate", "return", "wall_time",
                  "obs", "method", "policy", "value", "success", "run_id", "sources"]  # fmt: skip
RUN_DIR_KEY = ["suite", "task", "variant", "seed", "run_id"]  # the columns that name one run directory
CONTINUED_FROM = "continued_from"  # run.json: the shorter run a run was copied from to continue (kept on resume)


def write_run_meta(run: RunSpec, directory: Path, sources: dict[str, str]) -> None:
    """run.json: what the run is, the prior sources it resolved, the weights of its local prior
    checkpoints, and the code commit it runs on. Refuses (UsageError) a run whose recorded weights
    differ from what its priors would load now: it would continue with other priors."""
    from priorzoo.report.report import code_commit

    weights = checkpoint_weights(run.config.priors)
    recorded = recorded_weights(directory)
    if recorded is not None and (change := checkpoints_change(recorded, weights)):
        raise UsageError(f"'{directory}': {change}; restore that checkpoint to resume the run, or start afresh "
                         "in a new --out")  # fmt: skip
    path = directory / "run.json"
    kept = {k: v for k, v in (json.loads(path.read_text()) if path.is_file() else {}).items() if k == CONTINUED_FROM}
    directory.mkdir(parents=True, exist_ok=True)
    meta = {"suite": run.suite, "task": run.task, "variant": run.variant, "seed": run.seed,
            "run_id": run.run_id, "sources": sources, "weights": weights, "commit": code_commit(), **kept}  # fmt: skip
    atomic_write(path, json.dumps(meta, indent=2))


def recorded_weights(directory: Path) -> dict[str, dict[str, str]] | None:
    """The checkpoint weights a run directory's run.json records; None without run.json or when
    it records none (written before runs recorded them)."""
    path = directory / "run.json"
    return json.loads(path.read_text()).get("weights") if path.is_file() else None


def last_eval_frame(directory: Path) -> int:
    """The frame of a run directory's last evaluation; -1 before its first."""
    path = directory / EVAL_CSV
    ev = pd.read_csv(path) if path.exists() else None
    return int(ev.frame.max()) if ev is not None and len(ev) > 0 else -1


def configured_frames(directory: Path) -> int | None:
    """The frames a run directory's config.json asks for; None without one."""
    path = directory / CONFIG
    return json.loads(path.read_text())["frames"] if path.is_file() else None


def is_finished(run: RunSpec, directory: Path) -> bool:
    """Its last evaluation is at (or past) the requested frames."""
    return last_eval_frame(directory) >= run.config.frames


def has_checkpoint(directory: Path) -> bool:
    """Whether a run directory holds a checkpoint (a run not finished resumes from it)."""
    return (directory / CHECKPOINT).is_file()


def run_status(run: RunSpec, directory: Path) -> str:
    """Where a run stands in its directory, as a dry run lists it: finished, resumes at a frame, or new."""
    if is_finished(run, directory):
        return "finished"
    return f"resumes at {checkpoint_counters(directory).frame}" if has_checkpoint(directory) else "new"


def reuse_finished(runs: list[RunSpec], out: Path, roots: list[Path], log: Callable[[str], None] = print) -> int:
    """Copy into OUT the finished runs of other benches (`roots`, searched recursively) that have
    the same configuration (task, seed, run_id) as a run of this bench that is not started, or
    stopped short of this bench's frames with no checkpoint to resume from (a committed 100k run
    asked for at 200k); returns how many (those copied to continue, below, aside). Rows past
    where a run of this bench's frames stops are left out (a source extended to 200k frames is the
    same run at 100k), its config.json is this run's, and its run.json says where it came from:
    the copy reads as if trained here, so a configuration two suites share is computed once.
    Frames are not part of a configuration, so one may be found at several lengths (fig2's 100k
    and 300k DrQ-v2): any that reaches this bench's frames serves. A run found only shorter,
    finished with its checkpoint and replay/ (kept: no --drop-replay), is copied whole for this bench
    to continue from where it stopped: the same run as one trained to these frames in one go
    (tests/test_bench.py), its first frames computed once."""
    found: dict[tuple[str, int, str], list[Path]] = {}
    for root in roots:
        for meta_path in sorted(Path(root).glob("**/run.json")):
            meta = json.loads(meta_path.read_text())
            if {"task", "seed", "run_id"} <= meta.keys():
                found.setdefault((meta["task"], meta["seed"], meta["run_id"]), []).append(meta_path.parent)
    copied = 0
    for run in runs:
        target = run.directory(out)
        if has_checkpoint(target) or is_finished(run, target):
            continue  # it resumes, or is done, where it is
        reached = {s: last_eval_frame(s) for s in found.get((run.task, run.seed, run.run_id), [])
                   if s.resolve() != target.resolve()}  # fmt: skip
        long_enough = [s for s, frame in reached.items() if frame >= run.config.frames]
        # finished at fewer frames (its config's), with the checkpoint it stopped at and its replay
        stopped = [s for s, frame in reached.items() if s not in long_enough and has_checkpoint(s)
                   and (frames := configured_frames(s)) is not None and frame >= frames]  # fmt: skip
        shorter = [s for s in stopped if (s / REPLAY).is_dir()]  # --drop-replay leaves nothing to continue
        if stopped and not shorter and not long_enough:
            log(f"{run.label}: finished at {reached[stopped[0]]:,} frames in {stopped[0]}, not continued: "
                "its replay/ was dropped (--drop-replay); it trains from the start")  # fmt: skip
        weights = checkpoint_weights(run.config.priors)  # the same spec may load other weights than then
        changes = {s: reuse_change(s, weights) for s in long_enough or shorter}
        source = next((s for s, change in changes.items() if change is None), None)
        if source is None:
            if changes:
                first, change = next(iter(changes.items()))
                log(f"{run.label}: finished in {first}, not reused: {change}")
            continue
        if not long_enough:
            continue_from(source, target, run)
            log(f"{run.label}: finished at {reached[source]:,} frames in {source}, copied to continue")
            continue
        meta = json.loads((source / "run.json").read_text())
        evals = pd.read_csv(source / EVAL_CSV)
        # a run stops at its first evaluation at or past its frames (episodes need not end on them)
        end = int(evals.frame[evals.frame >= run.config.frames].min())
        target.mkdir(parents=True, exist_ok=True)
        for name, rows in ((EVAL_CSV, evals), (TRAIN_CSV, pd.read_csv(source / TRAIN_CSV))):
            atomic_write(target / name, lambda tmp, rows=rows: rows[rows.frame <= end].to_csv(tmp, index=False))
        atomic_write(target / CONFIG, run.config.dumps())
        meta.update(suite=run.suite, variant=run.variant, copied_from=str(source))
        atomic_write(target / "run.json", json.dumps(meta, indent=2))
        log(f"{run.label}: finished in {source}, copied")
        copied += 1
    return copied


def continue_from(source: Path, target: Path, run: RunSpec) -> None:
    """Copy the finished, shorter run `source` whole into `target` (nothing resumable is there: a
    run with no checkpoint starts again), labelled with this run's suite and variant."""
    if target.exists():
        shutil.rmtree(target)
    shutil.copytree(source, target, ignore=shutil.ignore_patterns(LOCK_FILE))
    atomic_write(target / CONFIG, run.config.dumps())  # its frames: not finished until it trains on
    meta = json.loads((source / "run.json").read_text())
    meta.update({"suite": run.suite, "variant": run.variant, CONTINUED_FROM: str(source)})
    atomic_write(target / "run.json", json.dumps(meta, indent=2))


def reuse_change(source: Path, weights: dict[str, dict[str, str]]) -> str | None:
    """Why a finished run at `source` may not stand in for a run whose checkpoints have `weights`;
    None when it may."""
    meta = json.loads((source / "run.json").read_text())
    if "weights" in meta:
        return checkpoints_change(meta["weights"], weights)
    return "it does not record its checkpoints' weights" if weights else None  # trained before runs recorded them


def collect(out: Path, runs: list[RunSpec] | None = None) -> pd.DataFrame:
    """The tidy table of every evaluation of every run under OUT/runs. With `runs` (the bench's
    current runs), a directory of an older configuration of one of them (same suite, task,
    variant and seed, another run_id: e.g. a bench re-run with another --prior) is left out, so
    that the table and the report show the current command's runs, not a mix; it stays on disk."""
    current = {(r.suite, r.task, r.variant, r.seed): r.run_id for r in runs or ()}
    frames = []
    for meta_path in sorted((out / "runs").glob("**/run.json")):
        directory = meta_path.parent
        if not (directory / EVAL_CSV).exists():
            continue
        meta = json.loads(meta_path.read_text())
        if current.get((meta["suite"], meta["task"], meta["variant"], meta["seed"]), meta["run_id"]) != meta["run_id"]:
            continue  # superseded by the current configuration of the same run
        cfg = json.loads((directory / CONFIG).read_text())
        ev = pd.read_csv(directory / EVAL_CSV)
        if ev.empty:
            continue
        for key in RUN_DIR_KEY:
            ev[key] = meta[key]
        ev["obs"], ev["method"] = cfg["obs"], cfg["method"]
        for kind in ("policy", "value", "success"):
            ev[kind] = cfg["priors"][kind].split("=", 1)[1]
        ev["sources"] = json.dumps(meta.get("sources", {}), sort_keys=True)
        frames.append(ev)
    if not frames:
        return pd.DataFrame(columns=RESULT_COLUMNS)
    table = pd.concat(frames, ignore_index=True)
    return table[RESULT_COLUMNS].sort_values(RUN_DIR_KEY + ["frame"], kind="stable", ignore_index=True)


def write_results(out: Path, runs: list[RunSpec] | None = None) -> Path:
    """Rebuild OUT/results.csv from the run directories (see `collect`), atomically."""
    table = collect(out, runs)
    return atomic_write(out / "results.csv", lambda tmp: table.to_csv(tmp, index=False))


def prior_lines(out: Path, specs: tuple[str, ...] = (), tasks: list[str] | None = None) -> pd.DataFrame | None:
    """Policy priors evaluated alone (the figures' horizontal lines), measured once per task and
    kept in OUT/prior_lines.csv; with no specs, whatever that file already holds."""
    from priorzoo.priors.quality import quality_table
    from priorzoo.report.figures import alone_name

    csv = out / "prior_lines.csv"
    if specs:
        quality_table(specs, tasks or [], episodes=20, seed=0, csv=csv, progress=False)
    if not csv.exists():
        return None
    q = pd.read_csv(csv)
    q = q[q.kind == "policy"]
    return pd.DataFrame({"task": q.task, "name": q.spec.str.split("=", n=1).str[1].map(alone_name),
                         "success_rate": q.success_rate})  # fmt: skip


def filmed_runs(folder: Path, table: pd.DataFrame) -> pd.DataFrame:
    """The run directory of the lowest seed of each suite, task and variant of a results table
    (the one whose evaluation videos the report shows)."""
    first = table.sort_values("seed", kind="stable").drop_duplicates(["suite", "task", "variant"])
    dirs = [run_directory(folder, r.suite, r.task, r.variant, int(r.seed), str(r.run_id)) for r in first.itertuples()]
    return first[["suite", "task", "variant", "seed"]].assign(directory=dirs)


def finished_rows(table: pd.DataFrame, folder: Path) -> pd.DataFrame:
    """The rows of the runs that reached the frames their config.json asks for (a run still in
    progress would pull its variant's seed mean down at the frames it has not reached yet)."""
    keep = []
    for key, rows in table.groupby(RUN_DIR_KEY, sort=False):
        frames = configured_frames(run_directory(folder, *key))
        if frames is not None and rows.frame.max() >= frames:
            keep.append(rows)
    if not keep:
        raise UsageError(f"no run under '{folder}' has reached its frames yet (leave out --finished to see them)")
    return pd.concat(keep)


def write_bench_report(results: Path, meta: dict | None = None, out: Path | None = None,
                       finished: bool = False) -> Path:  # fmt: skip
    """The report (figure, tables, Markdown) of a bench directory or results CSV; `finished`: of
    the runs that reached their frames only."""
    import sys

    from priorzoo.bench.suite import load_suite
    from priorzoo.report.report import collect_meta, load_results, write_report

    folder = results if results.is_dir() else results.parent
    table = load_results(results)
    if finished:
        table = finished_rows(table, folder)
    order = []  # variants in their suite's order (the table itself is sorted by name)
    sweep, figures = None, None  # a single suite's [sweep] and [[figures]], if it has them
    for name in table.suite.unique():
        try:
            suite = load_suite(name)
        except UsageError:  # a suite file that is no longer around: keep the table's order
            continue
        order += [v.name for v in suite.variants]
        if table.suite.nunique() == 1:
            sweep = (suite.sweep.label, suite.sweep.values) if suite.sweep is not None else None
            figures = suite.figures
    order += [v for v in table.variant.unique() if v not in order]
    full = {**collect_meta(" ".join(["priorzoo", *sys.argv[1:]])), **(meta or {})}
    return write_report(table, out or folder / "report", prior_lines=prior_lines(folder), meta=full,
                        variant_order=order, filmed=filmed_runs(folder, table), sweep=sweep, figures=figures)  # fmt: skip
