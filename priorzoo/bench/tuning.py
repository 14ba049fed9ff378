"""Choosing presets on the tuning split: a tuning suite's runs, its fixed rule, its winners.

`priorzoo tune SUITE --out DIR` runs a suite with a `[tuning]` table on the resumable bench
harness (priorzoo.bench.run), then, for each preset its `[tuning.choose]` names, scores every
candidate variant by the suite's rule over all of its (task, seed) runs and writes

    DIR/selection.md    the rule, every candidate's settings and scores, the winners
    DIR/selection.csv   one row per run: its score, final success and whether it finished
    DIR/winners.toml    the winning presets in priorzoo/presets.toml's format

A preset is chosen only when every run of every candidate has finished: a partial tuning says
which runs are missing and names no winner. `priorzoo.bench.suite.check_tuning` already refused
evaluation tasks and unequal budgets when the suite was loaded.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from priorzoo.agent import agent_entry
from priorzoo.bench.run import run_bench
from priorzoo.bench.store import collect
from priorzoo.bench.suite import TUNING_RULES, RunSpec, Suite, Variant, expand, load_suite
from priorzoo.errors import UsageError
from priorzoo.files import atomic_write
from priorzoo.methods import PRESET_TABLES, get_method
from priorzoo.report.stats import final_scores, mean_scores

TUNING_SCALE = "cpu"  # presets are chosen for the state agent; `paper` stays the published settings


def run_scores(table: pd.DataFrame, runs: list[RunSpec]) -> pd.DataFrame:
    """One row per expected run: variant, method, task, seed, whether it reached its frames and,
    if it did, its last frame, `auc` (mean success over the evaluations after frame 0) and
    `final`; a run in progress or not started gets frame -1 and no scores, so that the selection
    made while a bench runs is the one its finished runs alone give (what a commit of them holds).
    `table`: the runs' evaluations (priorzoo.bench.store.collect: current configurations only)."""
    key = ["task", "variant", "seed"]
    evals = table[table.frame > 0]
    auc = mean_scores(evals).set_index(key).success_rate if len(evals) else pd.Series(dtype=float)
    final = final_scores(evals).set_index(key) if len(evals) else pd.DataFrame(columns=["frame", "success_rate"])
    rows = []
    for run in runs:
        at = (run.task, run.variant, run.seed)
        done = at in final.index and int(final.frame[at]) >= run.config.frames
        rows.append({"variant": run.variant, "method": run.config.method, "task": run.task, "seed": run.seed,
                     "frame": int(final.frame[at]) if done else -1, "finished": done,
                     "auc": auc[at] if done else float("nan"),
                     "final": final.success_rate[at] if done else float("nan")})  # fmt: skip
    return pd.DataFrame(rows)


@dataclass(frozen=True)
class Choice:
    key: str  # "method.preset"
    candidates: pd.DataFrame  # variant, auc, final, finished, runs (in the suite's order)
    winner: str | None  # None until every candidate's runs have finished


def choose(suite: Suite, scores: pd.DataFrame) -> list[Choice]:
    """Apply the suite's rule (TUNING_RULES) to each preset it chooses."""
    choices = []
    for key, names in suite.tuning.choose.items():
        rows = []
        for name in names:
            s = scores[scores.variant == name]
            done = s[s.finished]
            rows.append({"variant": name, "auc": done.auc.mean(), "final": done.final.mean(),
                         "finished": len(done), "runs": len(s)})  # fmt: skip
        table = pd.DataFrame(rows)
        complete = bool((table.finished == table.runs).all()) and len(table) > 0
        # the rule "auc": highest mean; Python's max keeps the first of equals, i.e. the one listed first
        winner = max(rows, key=lambda r: r["auc"])["variant"] if complete else None
        choices.append(Choice(key, table, winner))
    return choices


def preset_tables(variant: Variant) -> dict[str, dict]:
    """A variant's configuration as a preset (reward / agent / run tables): the preset it starts
    from plus everything it sets, so that the preset rebuilds the variant's runs exactly."""
    method = get_method(variant.method)
    tables = {t: dict(v) for t, v in method.presets.get(variant.preset, {}).items() if t in PRESET_TABLES}
    agent_fields = {f.name for f in dataclasses.fields(agent_entry(method.agent).config)}
    if variant.alpha is not None:
        tables.setdefault("reward", {})["alpha"] = variant.alpha
    if variant.beta is not None:
        tables.setdefault("agent", {})["beta"] = variant.beta
    for key, value in variant.train.items():
        if key == "reward_scale":
            tables.setdefault("reward", {})["scale"] = value
        else:
            tables.setdefault("agent" if key in agent_fields else "run", {})[key] = value
    return {t: tables[t] for t in PRESET_TABLES if tables.get(t)}


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    raise TypeError(f"a preset value must be a number, a switch or a string, not {value!r}")


def presets_toml(presets: dict[str, dict[str, dict]], about: dict[str, str] | None = None) -> str:
    """Presets ("method.preset" -> tables) as presets.toml text, one inline table per line, with
    each preset's `about` line (where it comes from) when given."""
    lines = []
    for key, tables in presets.items():
        lines.append(f"[{key}]")
        if key in (about or {}):
            lines.append(f"about = {_toml_value(about[key])}")
        for table, values in tables.items():
            lines.append(f"{table} = {{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in values.items()) + " }")
        lines.append("")
    return "\n".join(lines)


def _settings(tables: dict[str, dict]) -> str:
    def shown(v: object) -> str:
        return ("on" if v else "off") if isinstance(v, bool) else f"{v:g}" if isinstance(v, float) else str(v)

    flat = [f"{k} {shown(v)}" for values in tables.values() for k, v in values.items()]
    return ", ".join(flat) or "the preset's own settings"


def write_selection(out: Path, suite: Suite, runs: list[RunSpec]) -> list[Choice]:
    """selection.csv, selection.md and (once chosen) winners.toml in OUT; returns the choices."""
    scores = run_scores(collect(out, runs), runs)
    atomic_write(out / "selection.csv", lambda tmp: scores.to_csv(tmp, index=False))
    choices = choose(suite, scores)
    by_name = {v.name: v for v in suite.variants}
    tasks = list(dict.fromkeys(r.task for r in runs))
    md = [f"# Tuning: {suite.description}", "",
          f"Suite `{suite.name}`, scale `{TUNING_SCALE}`: tasks {', '.join(tasks)} (none of the paper's eight), "
          f"{max(r.seed for r in runs)} seeds, {runs[0].config.frames:,} frames, priors "
          f"{', '.join(f'`{p}`' for p in suite.defaults)} for FAC.", "",
          f"**Rule** (`{suite.tuning.rule}`, fixed in the suite before the runs): {TUNING_RULES[suite.tuning.rule]}.",
          "", "Per run: `selection.csv`; the runs: `runs/`, `results.csv`; curves: `report/`.", ""]  # fmt: skip
    for c in choices:
        md += [f"## `{c.key}`: " + (f"**{c.winner}**" if c.winner else "not chosen yet"), ""]
        if c.winner is None:
            missing = int((c.candidates.runs - c.candidates.finished).sum())
            md += [f"{missing} of {int(c.candidates.runs.sum())} runs have not finished; no winner is named "
                   "before all have.", ""]  # fmt: skip
        per_task = scores[scores.finished].pivot_table(index="variant", columns="task", values="auc", aggfunc="mean")
        md += ["| variant | settings (over its preset `" + "` / `".join(sorted({by_name[n].preset for n in c.candidates.variant}))
               + "`) | " + " | ".join(f"AUC {t}" for t in tasks) + " | mean AUC | mean final | runs finished |",
               "|---|---|" + "---|" * len(tasks) + "---|---|---|"]  # fmt: skip
        for row in c.candidates.itertuples():
            cells = [f"{per_task.loc[row.variant, t]:.2f}" if row.variant in per_task.index and t in per_task
                     and pd.notna(per_task.loc[row.variant, t]) else "-" for t in tasks]  # fmt: skip
            name = f"**{row.variant}**" if row.variant == c.winner else row.variant
            auc, final = (f"{row.auc:.3f}", f"{row.final:.2f}") if row.finished else ("-", "-")
            md.append(f"| {name} | {_settings(preset_tables(by_name[row.variant]))} | " + " | ".join(cells)
                      + f" | {auc} | {final} | {row.finished} / {row.runs} |")  # fmt: skip
        md.append("")
    atomic_write(out / "selection.md", "\n".join(md))
    winners = {c.key: preset_tables(by_name[c.winner]) for c in choices if c.winner}
    if winners:
        about = {c.key: f"'{c.winner}', chosen by `priorzoo tune {suite.name}` on {', '.join(tasks)} ({out}/)"
                 for c in choices if c.winner}  # fmt: skip
        atomic_write(out / "winners.toml", presets_toml(winners, about))
    return choices


def run_tuning(suite: str, out: Path, select_only: bool = False, log: Callable[[str], None] = print,
               **bench) -> list[Choice] | None:  # fmt: skip
    """Run (or resume) a tuning suite into `out` and choose its presets; None for a dry run.
    `bench`: how to run it (run_bench's workers, executor, device, group, ...: not its tasks, seeds
    or priors, which are the suite's budget). `select_only`: train nothing, only apply the rule to
    the runs in `out` (which must exist)."""
    s = load_suite(suite)
    if s.tuning is None:
        raise UsageError(f"suite '{s.name}' has no [tuning] table (the tuning suites: priorzoo/suites/tuning.toml)")
    if select_only and not Path(out).is_dir():
        raise UsageError(f"--select-only: '{out}' is not a tuning directory (nothing has run there)")
    dry_run = bench.get("dry_run", False)
    try:
        if not select_only:
            run_bench(suite, out, scale=TUNING_SCALE, log=log, **bench)
    finally:  # a stopped or partly failed tuning still reports what has finished
        if not dry_run and Path(out).is_dir():
            choices = write_selection(Path(out), s, expand(s, TUNING_SCALE))
            for c in choices:
                log(f"{c.key}: {c.winner or 'not chosen yet (runs missing)'}")
            log(f"selection: {Path(out) / 'selection.md'}")
    return None if dry_run else choices
