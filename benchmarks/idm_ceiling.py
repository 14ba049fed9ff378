"""How much of an action a window of frames can reveal: a linear read-out from the privileged state.

An inverse dynamics model sees frames; what it could at best recover of a_t depends on how much
of a_t shows in the frames it reads. This script measures that on the privileged state instead of
pixels: the hand position and gripper opening (state[:4]) at the frames of the IDM's window
(priorzoo.distill.idm.window_indices), their step-to-step displacements fitted to a_t by least
squares on random-action episodes, the error measured on held-out episodes, per action dimension,
as a fraction of the chance MSE (always predicting the mean action). A network on pixels can do
better than a linear fit only where the relation is non-linear, and worse where pixels blur the
positions, so this is a reference point, not a bound.

The frames come from one camera, which shows no motion along its line of sight. `--view` adds
what a camera sees, still without pixels: the exact 2D projections, in pixels of the task's
camera at `--size` (`MetaWorldEnv.arm_keypoints`), of the hand alone and of every Sawyer body
(the arm's pose also shows depth), with Gaussian noise of a few tenths of a pixel to stand for a
keypoint tracker's error.

    python benchmarks/idm_ceiling.py                       # the paper's 8 tasks, windows 2-8
    python benchmarks/idm_ceiling.py --view                # and the single camera's read-out
    python benchmarks/idm_ceiling.py --tasks hammer --episodes 16 --windows 2,6
    python benchmarks/idm_ceiling.py --state-noise --episodes 16   # how exact a per-frame estimate must be

`--state-noise` asks what an IDM that estimated the state from each frame would need: the same
read-out (the displacements and the positions themselves, since the gripper's action is a
position target), with independent Gaussian noise on the gripper opening alone, then on the hand
position alone, at each frame.
"""

from __future__ import annotations

import argparse
import zlib

import numpy as np

from priorzoo.distill.idm import DIMS, window_indices
from priorzoo.envs import MetaWorldEnv
from priorzoo.tasks import PAPER_TASKS, get_task


def random_episodes(task: str, episodes: int, seed: int, size: int) -> list[dict[str, np.ndarray]]:
    """Uniform random play: per episode `state` (T+1, 4: hand xyz, gripper opening), `arm`
    (T+1, bodies, 2: the camera's view of each arm body), `hand` (T+1, 1, 2), `action` (T, 4)."""
    rng = np.random.default_rng([seed, zlib.crc32(task.encode())])
    env = MetaWorldEnv(get_task(task), seed=seed, image_size=size)
    hand = env.arm_bodies.index("hand")
    out = []
    for e in range(episodes):
        states, points, actions = [env.reset(int(rng.integers(2**31))).state[:4]], [env.arm_keypoints()], []
        for _ in range(env.steps_per_episode):
            a = rng.uniform(-1, 1, 4).astype(np.float32)
            step = env.step(a)
            states.append(step.state[:4])
            points.append(env.arm_keypoints())
            actions.append(a)
            if step.last:
                break
        arm = np.array(points)
        out.append({"state": np.array(states), "arm": arm, "hand": arm[:, hand : hand + 1],
                    "action": np.array(actions), "camera": env.camera})  # fmt: skip
    return out


def window_features(positions: np.ndarray, window: int) -> np.ndarray:
    """(T+1, ...) positions per frame -> (T, D * (window - 1) + 1): the displacements between
    the window's consecutive frames, and 1."""
    flat = positions.reshape(len(positions), -1)
    at = flat[window_indices(len(flat) - 1, window)]  # (T, window, D)
    steps = np.diff(at, axis=1).reshape(len(at), -1)
    return np.hstack([steps, np.ones((len(at), 1))])


def read_out(train: list, test: list, window: int, key: str = "state", noise: float = 0.0,
             rng: np.random.Generator | None = None) -> np.ndarray:  # fmt: skip
    """Held-out MSE per action dimension of the least-squares read-out of `key`'s positions,
    each observed with Gaussian noise of std `noise` (fitted and tested on noisy positions). Image
    positions are read out per camera (how a displacement in the image maps to an action depends
    on where the camera looks; a network tells the cameras apart from the frame)."""

    def features(eps: list) -> np.ndarray:
        return np.vstack([window_features(e[key] + (rng.normal(0, noise, e[key].shape) if noise else 0), window)
                          for e in eps])  # fmt: skip

    groups = sorted({e["camera"] for e in test}) if key != "state" else [None]
    errors = []
    for camera in groups:
        fit_on = [e for e in train if camera in (None, e["camera"])]
        tested = [e for e in test if camera in (None, e["camera"])]
        w, *_ = np.linalg.lstsq(features(fit_on), np.vstack([e["action"] for e in fit_on]), rcond=None)
        errors.append((features(tested) @ w - np.vstack([e["action"] for e in tested])) ** 2)
    return np.vstack(errors).mean(0)


def ratio_row(label: str, ratio: np.ndarray) -> str:
    return f"| {label} | " + " | ".join(f"{r:.2f}" for r in ratio) + " |"


def print_view(train: list, test: list, chance: np.ndarray, window: int, size: int, noises: list[float],
               seed: int) -> None:  # fmt: skip
    rng = np.random.default_rng(seed)
    bodies = train[0]["arm"].shape[1]
    print(f"\nwhat one camera shows ({size} px frames, window {window}): the same read-out of the 2D image "
          "positions, without the state's gripper opening (the pads are among the arm's bodies)")  # fmt: skip
    print(f"| positions read | keypoint noise (px) | {' | '.join(DIMS)} |")
    print("|---|---|" + "---|" * len(DIMS))
    print(ratio_row("hand xyz + gripper, 3D (the state) | -", read_out(train, test, window) / chance))
    for noise in noises:
        for key, label in (("hand", "hand"), ("arm", f"{bodies} arm bodies")):
            print(ratio_row(f"{label}, 2D | {noise:g}", read_out(train, test, window, key, noise, rng) / chance))


def print_state_noise(train: list, test: list, chance: np.ndarray, windows: list[int], seed: int) -> None:
    rng = np.random.default_rng(seed)

    def features(eps: list, window: int, dims: list[int], noise: float) -> np.ndarray:
        rows = []
        for e in eps:
            state = e["state"].copy()
            state[:, dims] += rng.normal(0, noise, state[:, dims].shape)
            at = state[window_indices(len(state) - 1, window)]
            rows.append(np.hstack([window_features(state, window), at.reshape(len(at), -1)]))
        return np.vstack(rows)

    actions = np.vstack([e["action"] for e in train]), np.vstack([e["action"] for e in test])
    print("\nper-frame state estimates: the read-out of the state's displacements and positions, with "
          "independent noise on one part of the state (gripper opening: 0.28-1, clipped at 1; hand: metres)")
    print(f"| window | noise on | noise std | {' | '.join(DIMS)} |")
    print("|---|---|---|" + "---|" * len(DIMS))
    for window in windows:
        for dims, label, noises in (([3], "gripper opening", (0, 0.005, 0.01, 0.02)),
                                    ([0, 1, 2], "hand xyz", (0.001, 0.002, 0.004))):  # fmt: skip
            for noise in noises:
                w, *_ = np.linalg.lstsq(features(train, window, dims, noise), actions[0], rcond=None)
                err = ((features(test, window, dims, noise) @ w - actions[1]) ** 2).mean(0)
                print(ratio_row(f"{window} | {label} | {noise:g}", err / chance))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", default=",".join(PAPER_TASKS))
    parser.add_argument("--episodes", type=int, default=8, help="random-action episodes per task (a quarter held out)")
    parser.add_argument("--windows", default="2,4,6,8", help="IDM windows, in frames (even)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--view", action="store_true", help="also read out what the task camera shows")
    parser.add_argument("--size", type=int, default=84, help="--view: frame size in pixels")
    parser.add_argument("--view-window", type=int, default=6, help="--view: IDM window, in frames")
    parser.add_argument("--noise", default="0,0.1,0.3,1", help="--view: keypoint noise levels, in pixels")
    parser.add_argument("--state-noise", action="store_true", help="also read out noisy per-frame state estimates")
    args = parser.parse_args()
    train, test = [], []
    for task in args.tasks.split(","):
        eps = random_episodes(task.strip(), args.episodes, args.seed, args.size)
        held = max(1, len(eps) // 4)
        train += eps[:-held]
        test += eps[-held:]
    yt = np.vstack([e["action"] for e in test])
    chance = ((yt - np.vstack([e["action"] for e in train]).mean(0)) ** 2).mean(0)
    print(f"{len(train)} training and {len(test)} held-out random-action episodes "
          f"({len(yt)} held-out steps), tasks: {args.tasks}")  # fmt: skip
    print("held-out MSE / chance MSE of a linear read-out of the privileged hand and gripper positions")
    print(f"| window (frames) | frames read | {' | '.join(DIMS)} |")
    print("|---|---|" + "---|" * len(DIMS))
    for window in (int(w) for w in args.windows.split(",")):
        ratio = read_out(train, test, window) / chance
        frames = "o_t, o_t+1" if window == 2 else f"o_t-{window // 2 - 1} .. o_t+{window // 2}"
        print(ratio_row(f"{window} | {frames}", ratio))
    print("chance MSE per dimension: " + ", ".join(f"{d} {c:.3f}" for d, c in zip(DIMS, chance)))
    if args.state_noise:
        print_state_noise(train, test, chance, [6, 8], args.seed)
    if args.view:
        print_view(train, test, chance, args.view_window, args.size, [float(n) for n in args.noise.split(",")],
                   args.seed)  # fmt: skip


if __name__ == "__main__":
    main()
