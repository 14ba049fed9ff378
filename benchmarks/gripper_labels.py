"""What the IDM's gripper labels say, and what they would cost the expert.

    python benchmarks/gripper_labels.py --data runs/distill/grasp2 --tasks hammer,bin-picking --videos 20

Part 1 labels a data directory's first `--videos` noisy-expert videos per task with the IDM
(`--idm`, the shipped policy's labeller by default) and compares its pseudo-actions with the
actions executed and with the expert's clean action (recomputed from the stored state: the
scripted policy is a function of it): MSE per dimension, the slope of the gripper label on the
clean gripper command, and the labels' mean for each value the clean command takes.

Part 2 runs the scripted expert on the quality meter's episodes with its gripper command
replaced by what a policy that fits those labels exactly would output: the labels' mean for the
command's value (part 1's table; the clean command's nearest measured value), and, beside it,
the command at the labels' overall mean. x, y, z stay the expert's, so the success says what
the gripper labels alone cost. The state is read here to explain, never by a prior.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from priorzoo.distill.data import load_episodes
from priorzoo.distill.idm import DIMS, label_actions, load_idm
from priorzoo.priors.policy import scripted_policy
from priorzoo.priors.quality import EnvCache, quality_seed, rollout
from priorzoo.tasks import get_task


def label_table(data: Path, task_name: str, videos: int, idm) -> dict[float, float]:
    """Part 1 for one task; returns {clean gripper command: the labels' mean where it is given}."""
    episodes = [ep for ep in load_episodes(data, ("noisy",)) if ep.task == task_name][:videos]
    expert = scripted_policy(get_task(task_name))
    labels = np.concatenate([label_actions(idm, ep.frames) for ep in episodes])
    executed = np.concatenate([ep.actions for ep in episodes])
    clean = np.clip(np.concatenate([[expert.get_action(s) for s in ep.states[:-1]] for ep in episodes]), -1, 1)
    print(f"{task_name}: {len(episodes)} videos, {len(labels)} steps")
    for name, ref in (("executed", executed), ("clean expert", clean)):
        mse = ((labels - ref) ** 2).mean(0)
        print(f"  label MSE to the {name:<12} " + "  ".join(f"{d} {v:.3f}" for d, v in zip(DIMS, mse)))
    slope = np.polyfit(clean[:, 3], labels[:, 3], 1)[0]
    corr = np.corrcoef(clean[:, 3], labels[:, 3])[0, 1]
    print(f"  gripper label on the clean command: slope {slope:.2f}, correlation {corr:.2f}")
    means = {}
    commands = np.round(clean[:, 3], 2)
    for value in np.unique(commands):
        at = commands == value
        means[float(value)] = float(labels[at, 3].mean())
        print(f"  clean gripper {value:+.2f} ({at.mean():.0%} of steps): label mean {labels[at, 3].mean():+.2f} "
              f"(std {labels[at, 3].std():.2f}), executed mean {executed[at, 3].mean():+.2f}")  # fmt: skip
    means["overall"] = float(labels[:, 3].mean())
    return means


def expert_success(task_name: str, gripper, episodes: int, seed: int) -> float:
    """The expert's success with its gripper command replaced by `gripper(command)`."""
    task = get_task(task_name)
    expert = scripted_policy(task)

    def act(obs: dict) -> np.ndarray:
        a = np.clip(expert.get_action(obs["state"][0]), -1, 1)
        a[3] = gripper(a[3])
        return a

    with EnvCache(seed) as envs:
        env = envs.get(task, render=False)
        return float(np.mean([rollout(env, quality_seed(seed, i), act, [], False).success.max()
                              for i in range(episodes)]))  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="a data directory of `priorzoo distill data`")
    parser.add_argument("--tasks", default="hammer,bin-picking")
    parser.add_argument("--videos", type=int, default=20, help="noisy-expert videos per task to label")
    parser.add_argument("--idm", type=Path, default=Path("priorzoo/shipped/idm-keypoints-cpu"))
    parser.add_argument("--episodes", type=int, default=20, help="quality-meter episodes per replacement")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    idm, _ = load_idm(args.idm)
    for task in args.tasks.split(","):
        means = label_table(args.data, task, args.videos, idm)
        values = np.array([v for v in means if v != "overall"])
        by_value = lambda a: means[float(values[np.abs(values - a).argmin()])]  # noqa: E731
        overall = lambda a: means["overall"]  # noqa: E731
        for name, gripper in (("the expert's own", lambda a: a), ("the labels' mean per command", by_value),
                              (f"the labels' overall mean ({means['overall']:+.2f})", overall)):  # fmt: skip
            success = expert_success(task, gripper, args.episodes, args.seed)
            print(f"  expert with gripper = {name}: success {success:.2f}")


if __name__ == "__main__":
    main()
