"""A sweep: variants that differ in one number (the policy prior's noise level, say), drawn as
FAC's final success and frames to 90% against that number, with the prior's own success on the
same axis (a suite's `[sweep]` table names the variants and their values)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from priorzoo.report.figures import alone_name  # noqa: E402
from priorzoo.report.stats import (  # noqa: E402
    _rng,
    final_scores,
    frames_to_threshold,
    mean_score,
    scores_by_task,
    stratified_bootstrap_ci,
    threshold_column,
)

COLUMNS = ["value", "variant", "n_tasks", "n_runs", "final", "final_low", "final_high", "frames_to_90",
           "reached_90", "prior_alone"]  # fmt: skip


def sweep_table(results: pd.DataFrame, prior_lines: pd.DataFrame | None, values: dict[str, float], *,
                n_boot: int = 10_000, seed: int = 0) -> pd.DataFrame:  # fmt: skip
    """One row per swept variant present, in the order of its value: final success (mean over all
    runs, stratified-bootstrap 95% CI), frames to 90% (the seed-mean curve's, averaged over tasks;
    a task that never reaches 90% counts as its last evaluated frame, the budget), how many tasks
    reached 90%, and the mean success of the variant's policy prior alone over the same tasks.
    Every row covers the same tasks, those all present swept variants have runs on (a partial
    suite would otherwise draw averages over different task sets as one curve); no shared task:
    an empty table."""
    results = results[results.task.isin(shared_tasks(results, values))]
    by_variant = scores_by_task(final_scores(results))
    ft = frames_to_threshold(results, (0.9,))
    rows = []
    for variant, value in sorted(values.items(), key=lambda kv: kv[1]):
        if variant not in by_variant:
            continue
        tasks = by_variant[variant]
        mean, low, high = stratified_bootstrap_ci(list(tasks.values()), mean_score, n_boot=n_boot,
                                                  rng=_rng(seed, "sweep", variant))  # fmt: skip
        fv = ft[ft.variant == variant]
        reached = fv[threshold_column(0.9)].notna()
        frames = fv[threshold_column(0.9)].astype("Float64").where(reached, fv["last_frame"].astype("Float64"))
        policy = results.loc[results.variant == variant, "policy"].iloc[0] if "policy" in results else None
        alone = np.nan
        if prior_lines is not None and policy is not None:
            own = prior_lines[(prior_lines.name == alone_name(policy)) & prior_lines.task.isin(list(tasks))]
            alone = float(own.success_rate.mean()) if len(own) else np.nan
        rows.append(dict(value=value, variant=variant, n_tasks=len(tasks), n_runs=sum(map(len, tasks.values())),
                         final=mean, final_low=low, final_high=high, frames_to_90=float(frames.mean()),
                         reached_90=int(reached.sum()), prior_alone=alone))  # fmt: skip
    return pd.DataFrame(rows, columns=COLUMNS)


def shared_tasks(results: pd.DataFrame, values: dict[str, float]) -> list[str]:
    """The tasks on which every swept variant that has runs has some, sorted."""
    swept = results[results.variant.isin(list(values))]
    per_variant = [set(g.task) for _, g in swept.groupby("variant")]
    return sorted(set.intersection(*per_variant)) if per_variant else []


def plot_sweep(table: pd.DataFrame, label: str) -> Figure:
    """Final success (with its CI) and the prior alone on the left axis, frames to 90% on the
    right, against the swept value."""
    fig, ax = plt.subplots(figsize=(6.4, 4.4), layout="constrained")
    x = table["value"].to_numpy(float)
    ax.fill_between(x, table["final_low"], table["final_high"], color="C0", alpha=0.2, linewidth=0)
    ax.plot(x, table["final"], "o-", color="C0", label="FAC: final success (95% CI)")
    ax.plot(x, table["prior_alone"], "s--", color="#333333", label="policy prior alone")
    ax.set(xlabel=label, ylabel="success rate", ylim=(-0.03, 1.03))
    right = ax.twinx()
    right.plot(x, table["frames_to_90"] / 1000, "^:", color="C3", label="FAC: frames to 90% (k; budget if never)")
    right.set_ylabel("frames to 90% (thousands)")
    right.set_ylim(bottom=0)
    lines = ax.get_lines() + right.get_lines()
    # below the axes: inside, it covered the points at 0 success that the high noise levels end at
    fig.legend(lines, [line.get_label() for line in lines], loc="outside lower center", ncol=2, frameon=False,
               fontsize=8)
    return fig
