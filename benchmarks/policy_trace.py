"""Where a policy prior fails: its episodes traced beside the scripted expert, step by step.

    python benchmarks/policy_trace.py policy=distilled --task bin-picking --episodes 3

Runs the policy prior alone on the quality meter's episodes (the same seeds as
`priorzoo priors eval`), and prints per episode whether it succeeds, how close the hand comes to
the object (Meta-World's state: hand xyz at 0:3, gripper opening at 3, the first object at 4:7),
how far the object rises, and the mean absolute difference to the expert's action on the states
the prior visits, per action dimension; then, every `--every` steps, the hand, the object, the
prior's action and the expert's. The state is read here to explain, never by the prior.
"""

from __future__ import annotations

import argparse

import numpy as np

from priorzoo.priors.quality import EnvCache, quality_seed, rollout
from priorzoo.priors.registry import build_prior, needs_of
from priorzoo.priors.spec import parse_spec
from priorzoo.tasks import get_task


def trace(spec: str, task_name: str, episodes: int, every: int, seed: int) -> None:
    task, parsed = get_task(task_name), parse_spec(spec)
    frames = "frame" in needs_of(parsed)
    with EnvCache(seed) as envs:
        env = envs.get(task, render=frames)
        prior, expert = build_prior(parsed, task, seed), build_prior("policy=expert", task, seed)
        for i in range(episodes):
            ep = rollout(env, quality_seed(seed, i), lambda o: prior(o)[0], [prior, expert], frames)
            s = ep.obs["state"]
            ref = np.clip(expert({"state": s[:-1], "success": ep.success[:-1]}), -1.0, 1.0)
            reach = np.linalg.norm(s[:-1, 0:3] - s[:-1, 4:7], axis=1)
            diff = np.abs(ep.actions - ref).mean(0)
            print(f"episode {i}: first success {ep.first_success()}, closest hand-object {reach.min():.3f} m, "
                  f"object risen {s[:, 6].max() - s[0, 6]:.3f} m, |prior - expert| x {diff[0]:.2f} y {diff[1]:.2f} "
                  f"z {diff[2]:.2f} gripper {diff[3]:.2f}")  # fmt: skip
            for t in range(0, len(ep.actions), every):
                print(f"  step {t:3d}  hand {np.round(s[t, :3], 3)}  opening {s[t, 3]:.2f}  object {np.round(s[t, 4:7], 3)}"
                      f"  prior {np.round(ep.actions[t], 2)}  expert {np.round(ref[t], 2)}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("spec", help="a policy prior spec, e.g. policy=distilled")
    parser.add_argument("--task", required=True)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--every", type=int, default=25, help="print every N-th step")
    parser.add_argument("--seed", type=int, default=0, help="the quality meter's seed")
    args = parser.parse_args()
    trace(args.spec, args.task, args.episodes, args.every, args.seed)


if __name__ == "__main__":
    main()
