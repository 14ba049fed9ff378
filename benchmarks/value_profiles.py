"""Value priors along the value meter's expert episodes, drawn side by side per task.

    for t in drawer-open hammer; do for v in vip-indomain progress; do
      priorzoo priors profile value=$v --task $t --out reports/learned_priors/profiles/$t-$v.csv
    done; done
    python benchmarks/value_profiles.py reports/learned_priors/profiles

Reads every `<task>-<value>.csv` that `priorzoo priors profile` wrote into the folder and draws
`profiles.png` there: one panel per task, each value prior's episodes as thin lines and their
mean as a thick one, against the fraction of the way from reset (0) to the first success (1).
A value that orders progress rises from left to right; nothing is measured here.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from priorzoo.tasks import PAPER_TASKS  # noqa: E402


def split_name(stem: str) -> tuple[str, str]:
    """'drawer-open-vip-indomain' -> ('drawer-open', 'vip-indomain'): the task is a known task name."""
    for task in sorted(PAPER_TASKS, key=len, reverse=True):
        if stem.startswith(task + "-"):
            return task, stem[len(task) + 1 :]
    raise SystemExit(f"error: '{stem}.csv' does not start with one of the paper's tasks ({', '.join(PAPER_TASKS)})")


def draw(folder: Path) -> Path:
    files = sorted(folder.glob("*.csv"))
    if not files:
        raise SystemExit(f"error: no profile CSV in '{folder}' "
                         f"(priorzoo priors profile ... --out {folder}/TASK-VALUE.csv)")  # fmt: skip
    profiles: dict[str, dict[str, pd.DataFrame]] = {}
    for f in files:
        task, value = split_name(f.stem)
        profiles.setdefault(task, {})[value] = pd.read_csv(f)
    fig, axes = plt.subplots(1, len(profiles), figsize=(5 * len(profiles), 3.6), squeeze=False)
    for ax, (task, values) in zip(axes[0], profiles.items()):
        for color, (value, table) in zip(plt.rcParams["axes.prop_cycle"].by_key()["color"], values.items()):
            points = [c for c in table.columns if c not in ("episode", "steps")]
            x = [float(p) for p in points]
            for _, row in table.iterrows():
                ax.plot(x, row[points].to_numpy(float), color=color, alpha=0.15, lw=0.8)
            ax.plot(x, table[points].mean().to_numpy(float), color=color, lw=2.5, label=f"value={value}")
        ax.set(title=task, xlabel="fraction of the way to success", ylabel="value")
        ax.legend(fontsize=8)
    fig.tight_layout()
    out = folder / "profiles.png"
    fig.savefig(out, dpi=110)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("folder", type=Path, nargs="?", default=Path("reports/learned_priors/profiles"))
    print(f"written: {draw(ap.parse_args().folder)}")


if __name__ == "__main__":
    main()
