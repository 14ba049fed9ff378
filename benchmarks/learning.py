"""It learns: the state configuration reaching >= 90% eval success within 100k frames.

    python benchmarks/learning.py [--workers 2] [--out reports/learning] [--summary-only]

Runs (2 seeds each): DrQ-v2 with Meta-World's dense reward on drawer-close and
button-press-topdown, the latter also with one update per agent step and lr 3e-4 (with the
defaults the hand reaches the button but never presses it: reports/learning/README.md); FAC on
drawer-open with the discretized scripted expert as policy prior, no value prior and the
ground-truth 0/1 success prior, at the paper's alpha = 100 and at the stabilising alpha = 1.
Re-running resumes unfinished runs and skips finished ones. Prints a table and writes
`summary.md` (with the critic's late Q and loss, and the actor's squared distance to the prior:
alpha = 100 inflates Q); commit `*/config.json`, `*/eval.csv`, `*/train.csv` (not replay/ or
checkpoints).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pandas as pd

FRAMES = 100_000
FAC_PRIORS = ["policy=discretized", "value=none", "success=env"]
FAST = {"update_every_steps": 1, "lr": 3e-4}  # twice DrQ-v2's update ratio, SAC/TD3's learning rate
RUNS = [
    *(dict(task="drawer-close", method="drqv2", seed=s) for s in (1, 2)),
    *(dict(task="drawer-open", method="fac", seed=s, alpha=100, prior=FAC_PRIORS) for s in (1, 2)),
    *(dict(task="button-press-topdown", method="drqv2", seed=s) for s in (1, 2)),
    *(dict(task="drawer-open", method="fac", seed=s, alpha=1, prior=FAC_PRIORS) for s in (1, 2)),
    *(dict(task="button-press-topdown", method="drqv2", seed=s, set=FAST) for s in (1, 2)),
]


def name(run: dict) -> str:
    alpha = f"-alpha{run['alpha']:g}" if "alpha" in run else ""
    fast = "-u1-lr3e-4" if run.get("set") == FAST else ""
    return f"{run['task']}-{run['method']}{alpha}{fast}-s{run['seed']}"


def command(run: dict, out: Path) -> list[str]:
    cmd = [sys.executable, "-m", "priorzoo.cli", "train", "--task", run["task"], "--obs", "state",
           "--method", run["method"], "--frames", str(FRAMES), "--seed", str(run["seed"]),
           "--threads", "1", "--out", str(out / name(run))]  # fmt: skip
    if "alpha" in run:
        cmd += ["--alpha", str(run["alpha"])]
    for p in run.get("prior", []):
        cmd += ["--prior", p]
    for key, value in run.get("set", {}).items():
        cmd += ["--set", f"{key}={value:g}"]
    return cmd


def summarize(out: Path) -> pd.DataFrame:
    rows = []
    for run in RUNS:
        path = out / name(run) / "eval.csv"
        if not path.exists():
            continue
        ev = pd.read_csv(path)
        late = pd.read_csv(path.with_name("train.csv")).tail(50)  # the critic's scale at the end
        hit = ev[ev.success_rate >= 0.9]
        rows.append({"run": name(run), "frames": int(ev.frame.max()), "final": ev.success_rate.iloc[-1],
                     "best": ev.success_rate.max(),
                     "first >= 90%": int(hit.frame.iloc[0]) if len(hit) else "not reached",
                     "Q (last 50 ep.)": round(float(late.q.mean()), 1),
                     "critic loss": round(float(late.critic_loss.mean()), 1),
                     "||a - prior||^2": round(float(late.prior_gap.mean()), 3) if run["method"] == "fac" else "-",
                     "wall s": round(float(ev.wall_time.iloc[-1]))})  # fmt: skip
    return pd.DataFrame(rows)


def prior_alone(quality: Path = Path("reports/prior_quality/quality.csv")) -> str:
    """The FAC runs' policy prior measured on its own (benchmarks/prior_quality.py)."""
    if not quality.exists():
        return "Policy prior alone: not measured (run benchmarks/prior_quality.py)."
    q = pd.read_csv(quality)
    row = q[(q.spec == FAC_PRIORS[0]) & (q.task == "drawer-open")]
    if row.empty:
        return f"Policy prior alone: {FAC_PRIORS[0]} not in {quality}."
    r = row.iloc[0]
    return (f"The FAC runs' policy prior `{FAC_PRIORS[0]}` executed alone on drawer-open: success "
            f"{r.success_rate:.0%} over {r.episodes} episodes, mean L2 distance to the expert's action "
            f"{r.action_l2:.2f} (from `{quality}`).")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("reports/learning"))
    ap.add_argument("--summary-only", action="store_true", help="rewrite summary.md from the CSVs, train nothing")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    codes = [0]
    if not args.summary_only:
        cmds = [command(r, args.out) for r in RUNS]
        with ThreadPoolExecutor(args.workers) as pool:
            codes = list(pool.map(lambda c: subprocess.run(c).returncode, cmds))
    table = summarize(args.out)
    print(table.to_string(index=False))
    (args.out / "summary.md").write_text(
        "# State configuration learns (eval success, 20 episodes per point)\n\n"
        f"Command: `python benchmarks/learning.py --workers {args.workers}`\n\n" + table.to_markdown(index=False)
        + "\n\n" + prior_alone() + "\n"
    )
    sys.exit(max(codes))


if __name__ == "__main__":
    main()
