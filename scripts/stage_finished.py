"""Stage a reproduction's finished runs for a commit, while its bench may still be running:

    .venv/bin/python scripts/stage_finished.py [reports/fig2 reports/fig5 ...]

With no directory named: every figure's directory that `priorzoo claims` reads, so that the
claims rendered next count exactly the runs the commit holds. For each bench directory:
results.csv is cut down to the runs that reached their frames (the bench writes every run's rows,
those in progress too, whose directories are not committed), and `git add -f` stages it with each
finished run's config.json, eval.csv, train.csv and run.json (never its replay, checkpoint or
videos). Then commit, and render the report from the same runs:
`priorzoo figures DIR --finished --out DIR/report`.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pandas as pd

from priorzoo.bench.store import RUN_DIR_KEY, finished_rows
from priorzoo.bench.suite import run_directory
from priorzoo.errors import UsageError
from priorzoo.files import atomic_write
from priorzoo.rundir import CONFIG, EVAL_CSV, TRAIN_CSV

RUN_FILES = (CONFIG, EVAL_CSV, TRAIN_CSV, "run.json")


def stage(folder: Path) -> int:
    """Rewrite folder/results.csv to its finished runs and stage them; returns how many runs."""
    results = folder / "results.csv"
    if not results.is_file():
        raise UsageError(f"'{folder}' holds no results.csv (expected a bench directory, e.g. reports/fig2)")
    done = finished_rows(pd.read_csv(results), folder)
    atomic_write(results, lambda tmp: done.to_csv(tmp, index=False))
    runs = done[RUN_DIR_KEY].drop_duplicates()
    paths = [results] + [run_directory(folder, *key) / name for key in runs.itertuples(index=False)
                         for name in RUN_FILES]  # fmt: skip
    subprocess.run(["git", "add", "-f", "--", *map(str, paths)], check=True)
    return len(runs)


def claims_folders(reports: Path = Path("reports")) -> list[Path]:
    """The bench directories `priorzoo claims` reads that exist here."""
    from priorzoo.bench.claims import CLAIMS

    return [reports / f for f in sorted({c.figure for c in CLAIMS}) if (reports / f / "results.csv").is_file()]


if __name__ == "__main__":
    try:
        for folder in [Path(a) for a in sys.argv[1:]] or claims_folders():
            print(f"{folder}: {stage(folder)} finished runs staged")
    except UsageError as e:
        sys.exit(f"error: {e}")
