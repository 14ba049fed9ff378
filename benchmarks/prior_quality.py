"""How good is each training-free prior alone? The paper's horizontal lines (Fig. 2), measured.

    python benchmarks/prior_quality.py [--episodes 20] [--seed 0] [--out reports/prior_quality]

Runs `priorzoo.priors.quality.quality_table` for the expert-derived policy priors, the
state-distance value potential and the ground-truth-derived success priors on the paper's 8 tasks, 20 episodes each (episode seeds of
the quality split, see the module), writes `quality.csv` (every column, counts included) and
`quality.md`. Re-running skips rows already in the CSV. State only: no frame is rendered.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

SPECS = [
    "policy=expert",
    "policy=discretized",
    "policy=discretized-20",
    "policy=discretized-50",
    "policy=gaussian-30",
    "value=goal-distance",
    "success=env",
    "success=noisy-1.7-9.9",
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("reports/prior_quality"))
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    warnings.filterwarnings("ignore", message="Constant\\(s\\) may be too high")  # Meta-World's policies

    from priorzoo.priors.quality import markdown, quality_table
    from priorzoo.tasks import PAPER_TASKS

    args.out.mkdir(parents=True, exist_ok=True)
    table = quality_table(SPECS, list(PAPER_TASKS), args.episodes, args.seed, csv=args.out / "quality.csv")
    argv = " ".join(sys.argv[1:])
    command = f"python benchmarks/prior_quality.py{' ' + argv if argv else ''}"
    (args.out / "quality.md").write_text(
        "# Prior quality: each prior alone\n\n"
        f"Command: `{command}`\n\n"
        f"{args.episodes} episodes per row (episode seeds `episode_seed({args.seed}, 2, i)`), random layouts, "
        "action repeat 2, the task's horizon (125 frames; 175 for bin-picking and button-press-topdown). "
        "Policy: success at any step when executed alone; `action_l2` / `action_abs` = mean per-step L2 / "
        "per-dimension absolute distance to the scripted expert's action on the visited states. "
        "Success: false-positive rate = FP / negatives, false-negative rate = FN / positives, against the "
        "per-step ground truth, on every observation of scripted-expert and uniform-random episodes (pooled, "
        "and per source); the counts are frames. Full counts in `quality.csv`.\n\n" + markdown(table)
    )
    print(markdown(table))


if __name__ == "__main__":
    main()
