"""The learned priors beside the training-free ones: one headline number per prior and task.

    python benchmarks/quality_side_by_side.py [--out reports/learned_priors/side_by_side.md]

Reads the two committed quality tables (written by benchmarks/prior_quality.py and by
`priorzoo distill report`, both with priorzoo.priors.quality on the same episode seeds) and
writes Markdown tables: policy = success when executed alone; value = Spearman correlation with
progress along expert episodes, then with the env's dense reward along noisy-expert episodes (all,
and those that fail: where no progress t/T exists); success = false-positive / false-negative rate.
Nothing is measured here; the numbers are the CSVs'.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

TABLES = {"training-free (prior zoo)": Path("reports/prior_quality/quality.csv"),
          "learned here (priorzoo/shipped/)": Path("reports/learned_priors/quality.csv")}  # fmt: skip
SECTIONS = (("policy", "success_rate", "success alone"),
            ("value", "value_spearman", "Spearman with progress along expert episodes"),
            ("value", "value_noisy_spearman", "Spearman with the env's dense reward along noisy-expert episodes"),
            ("value", "value_failed_spearman", "the same, along the noisy-expert episodes that fail"),
            ("success", None, "false positives / false negatives"))  # fmt: skip


def headline(rows: pd.DataFrame, column: str | None) -> pd.Series:
    if column is None:  # success priors: two rates per cell
        return rows.fp_rate.map("{:.1%}".format) + " / " + rows.fn_rate.map("{:.1%}".format)
    return rows[column].map("{:.2f}".format)


def side_by_side(tables: dict[str, pd.DataFrame]) -> str:
    q = pd.concat([t.assign(source=name) for name, t in tables.items()], ignore_index=True)
    parts = []
    for kind, column, what in SECTIONS:
        rows = q[q.kind == kind].copy()
        if column is not None and column in rows:
            rows = rows[rows[column].notna()]  # rows measured before the column existed
        if not len(rows):
            continue
        rows["cell"] = headline(rows, column)
        grid = rows.pivot_table(index=["source", "spec"], columns="task", values="cell", aggfunc="first")
        if column is None:
            pooled = rows.groupby(["source", "spec"])[["false_pos", "negatives", "false_neg", "positives"]].sum()
            grid["all (pooled)"] = ((pooled.false_pos / pooled.negatives).map("{:.1%}".format) + " / "
                                    + (pooled.false_neg / pooled.positives).map("{:.1%}".format))  # fmt: skip
        else:
            grid["mean"] = rows.groupby(["source", "spec"])[column].mean().map("{:.2f}".format)
        parts.append(f"## {kind} priors: {what}\n\n{grid.reset_index().to_markdown(index=False)}\n")
    return "\n".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("reports/learned_priors/side_by_side.md"))
    args = ap.parse_args()
    tables = {name: pd.read_csv(path) for name, path in TABLES.items()}
    text = side_by_side(tables)
    args.out.write_text(
        "# Prior quality: learned beside training-free\n\n"
        f"Written by `python benchmarks/quality_side_by_side.py` from {', '.join(f'`{p}`' for p in TABLES.values())} "
        "(20 episodes per prior and task, the quality meters' episode seeds).\n\n" + text
    )
    print(text)


if __name__ == "__main__":
    main()
