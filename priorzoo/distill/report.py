"""reports/learned_priors/quality.md: what the learned checkpoints are and how good they are.

Built from the shipped checkpoint folders (their configs: commands, training data, metrics) and
the quality CSV that their pipelines fill (`--report-csv`), which holds `evaluate_prior` rows
in the format of `priorzoo priors eval --out` (the same rows; that command re-measures them).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from priorzoo.checkpoint import COMPONENT, find_checkpoints, read_config
from priorzoo.distill.success import pooled_counts
from priorzoo.priors.quality import load_rows, markdown

LEARNED = {(COMPONENT, "idm"), (COMPONENT, "opening"), ("policy", "distilled"), ("success", "classifier"),
           ("value", "vip-indomain"), ("value", "progress")}
HEADLINE = {
    "idm": ("val_mse", "val_chance_mse", *(f"val_{source}_mse_over_chance_{d}" for source in ("random", "noisy")
                                          for d in ("x", "y", "z", "gripper")), "val_keypoint_rms_px"),
    "distilled": ("mean_success_rate", "mean_action_l2", "label_mse", "val_true_mse"),
    "classifier": ("pooled_fp_rate", "pooled_fn_rate", "mean_fp_rate", "mean_fn_rate", "val_fp_rate", "val_fn_rate",
                   "threshold"),
    "opening": ("val_opening_rms", "val_noisy_opening_rms", "val_noisy_rule_agreement", "val_noisy_early_close_rate",
                "val_noisy_late_open_rate"),
    "vip-indomain": ("mean_value_spearman", "mean_value_goal_above_start", "val_spearman", "val_spearman_untrained"),
}
HEADLINE["progress"] = (*HEADLINE["vip-indomain"], "mean_value_noisy_spearman", "mean_value_failed_spearman")


def learned_checkpoints(root: Path) -> dict[str, tuple[Path, dict]]:
    found = {}
    for name, folder in find_checkpoints(root).items():
        config = read_config(folder)
        if (config["kind"], config["name"]) in LEARNED:
            found[name] = (folder, config)
    return found


def write_quality_report(root: Path, csv: Path, out: Path) -> Path:
    checkpoints = learned_checkpoints(root)
    table = load_rows(csv) if Path(csv).is_file() else None
    if table is not None:
        table = table[table.spec.isin([f"{c['kind']}={c['name']}@{f}" for f, c in checkpoints.values()])]
    lines = ["# Learned priors: quality", "",
             "The priors trained here by `priorzoo distill` (priorzoo/distill/), shipped under "
             f"`{root}/`, measured alone by `evaluate_prior` (priorzoo/priors/quality.py: policy = "
             "success when executed alone; value = Spearman of the value with progress along scripted-"
             "expert episodes; success = FP/FN against ground truth over expert and random episodes; "
             "new layouts, never seen in training).", "",
             "## Checkpoints", "", "| checkpoint | spec | tasks | headline metrics |", "|---|---|---|---|"]  # fmt: skip
    for name, (folder, config) in checkpoints.items():
        shown = ", ".join(f"{k} {config['metrics'][k]:.4g}" for k in HEADLINE[config["name"]] if k in config["metrics"])
        spec = f"`{config['kind']}={config['name']}@{folder}`"
        if config["name"] == "idm":
            spec = "(labels videos for policy=distilled)"
        if config["name"] == "opening":
            spec = "(labels the gripper for `distill policy --opening`)"
        lines.append(f"| `{name}` | {spec} | {len(config['tasks'])} | {shown} |")
    lines += ["", "The inverse dynamics model is no prior by itself; its error is on held-out episodes of "
              "its data (MSE over the 4 action dimensions; per dimension and source, MSE over the chance MSE "
              "of always predicting the mean action: 1 = no signal). Nor is the opening reader: its error is "
              "the RMS of the fingers' opening it reads on held-out episodes, and how often the gripper rule on "
              "it departs from the rule on the state's opening (early closes before the first close, late "
              "opens after it).", ""]  # fmt: skip
    if table is not None and len(table):
        episodes = sorted(set(table.episodes))
        lines += [f"## Quality alone, per task ({', '.join(map(str, episodes))} episodes per task)", "",
                  markdown(table).rstrip("\n"), ""]  # fmt: skip
        pooled = _pooled_success(table)
        if pooled:
            lines += ["Success classifier over all tasks (frames pooled): " + pooled, ""]
        specs = " ".join(dict.fromkeys(table.spec))
        lines += ["Re-measure (resumes rows already in the CSV):", "", "```bash",
                  f"priorzoo priors eval {specs} --episodes {episodes[0]} --out {csv}", "```", ""]  # fmt: skip
    lines += ["## How each checkpoint was made", ""]
    for name, (_, config) in checkpoints.items():
        training = config.get("training", {})
        wall = f" ({training['wall_s'] / 60:.1f} min of training)" if "wall_s" in training else ""
        lines += [f"`{name}`{wall}: {config.get('description', '')}", "", "```bash",
                  config["train_command"].replace(" && ", " &&\n  "), "```", ""]  # fmt: skip
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines))
    return out


def _pooled_success(table: pd.DataFrame) -> str:
    rows = table[table.kind == "success"]
    if not len(rows):
        return ""
    c = pooled_counts(rows.to_dict("records"))
    return (f"FP {c['pooled_fp_rate']:.1%} ({c['false_pos']}/{c['negatives']}), FN {c['pooled_fn_rate']:.1%} "
            f"({c['false_neg']}/{c['positives']}); the paper's classifier: 1.7% / 9.9%.")  # fmt: skip
