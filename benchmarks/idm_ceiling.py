"""How much of an action a window of frames can reveal: a linear read-out from the privileged state.

An inverse dynamics model sees frames; what it could at best recover of a_t depends on how much
of a_t shows in the frames it reads. This script measures that on the privileged state instead of
pixels: the hand position and gripper opening (state[:4]) at the frames of the IDM's window
(priorzoo.distill.idm.window_indices), their step-to-step displacements fitted to a_t by least
squares on random-action episodes, the error measured on held-out episodes, per action dimension,
as a fraction of the chance MSE (always predicting the mean action). A network on pixels can do
better than a linear fit only where the relation is non-linear, and worse where pixels blur the
positions, so this is a reference point, not a bound.

    python benchmarks/idm_ceiling.py                       # the paper's 8 tasks, windows 2-8
    python benchmarks/idm_ceiling.py --tasks hammer --episodes 16 --windows 2,6
"""

from __future__ import annotations

import argparse
import zlib

import numpy as np

from priorzoo.distill.idm import DIMS, window_indices
from priorzoo.envs import MetaWorldEnv
from priorzoo.tasks import PAPER_TASKS, get_task


def random_episodes(task: str, episodes: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(states (T+1, 4): hand xyz and gripper opening, actions (T, 4)) of uniform random play."""
    rng = np.random.default_rng([seed, zlib.crc32(task.encode())])
    env = MetaWorldEnv(get_task(task), seed=seed)
    out = []
    for e in range(episodes):
        states, actions = [env.reset(int(rng.integers(2**31))).state[:4]], []
        for _ in range(env.steps_per_episode):
            a = rng.uniform(-1, 1, 4).astype(np.float32)
            step = env.step(a)
            states.append(step.state[:4])
            actions.append(a)
            if step.last:
                break
        out.append((np.array(states), np.array(actions)))
    return out


def window_features(states: np.ndarray, window: int) -> np.ndarray:
    """(T, 4 * (window - 1) + 1): the displacements between the window's consecutive frames, and 1."""
    at = states[window_indices(len(states) - 1, window)]  # (T, window, 4)
    steps = np.diff(at, axis=1).reshape(len(at), -1)
    return np.hstack([steps, np.ones((len(at), 1))])


def read_out(train: list, test: list, window: int) -> np.ndarray:
    """Held-out MSE per action dimension of the least-squares read-out."""
    x = np.vstack([window_features(s, window) for s, _ in train])
    y = np.vstack([a for _, a in train])
    w, *_ = np.linalg.lstsq(x, y, rcond=None)
    xt = np.vstack([window_features(s, window) for s, _ in test])
    yt = np.vstack([a for _, a in test])
    return ((xt @ w - yt) ** 2).mean(0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", default=",".join(PAPER_TASKS))
    parser.add_argument("--episodes", type=int, default=8, help="random-action episodes per task (a quarter held out)")
    parser.add_argument("--windows", default="2,4,6,8", help="IDM windows, in frames (even)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    train, test = [], []
    for task in args.tasks.split(","):
        eps = random_episodes(task.strip(), args.episodes, args.seed)
        held = max(1, len(eps) // 4)
        train += eps[:-held]
        test += eps[-held:]
    yt = np.vstack([a for _, a in test])
    chance = ((yt - np.vstack([a for _, a in train]).mean(0)) ** 2).mean(0)
    print(f"{len(train)} training and {len(test)} held-out random-action episodes "
          f"({len(yt)} held-out steps), tasks: {args.tasks}")  # fmt: skip
    print("held-out MSE / chance MSE of a linear read-out of the privileged hand and gripper positions")
    print(f"| window (frames) | frames read | {' | '.join(DIMS)} |")
    print("|---|---|" + "---|" * len(DIMS))
    for window in (int(w) for w in args.windows.split(",")):
        ratio = read_out(train, test, window) / chance
        frames = "o_t, o_t+1" if window == 2 else f"o_t-{window // 2 - 1} .. o_t+{window // 2}"
        print(f"| {window} | {frames} | " + " | ".join(f"{r:.2f}" for r in ratio) + " |")
    print("chance MSE per dimension: " + ", ".join(f"{d} {c:.3f}" for d, c in zip(DIMS, chance)))


if __name__ == "__main__":
    main()
