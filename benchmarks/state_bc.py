"""Perfect perception: the distilled policy's videos cloned on the privileged state instead of pixels.

    python benchmarks/state_bc.py --data runs/distill/grasp2 --task bin-picking --epochs 16 100

Trains an MLP (39 -> 256 -> 256 -> 4, tanh; inputs standardised) by regression on the true
actions of the noisy-expert videos of one task that succeed, split as `priorzoo distill policy
--successful-only` splits them (the last 20% held out, whole videos), and runs it alone on the
quality meter's episodes. `--idm PATH` also trains it on that IDM's pseudo-actions of the same
videos: what the labels cost when perception is perfect. Beside the image learner's numbers on
the same videos (`distill policy --labels true --successful-only`, reports/learned_priors/
policy_diagnosis.md), it says whether the videos hold enough to learn the task when perception
is perfect: if the state learner succeeds where the image learner does not, the image learner is
what to improve, not the data. `--mixed` splits the IDM's labels into arm and gripper, and tries
a gripper read from the fingers' opening (the state's, and one read from where the IDM locates
the arm, fitted on the IDM's own training data; with `--opening PATH`, also the one an opening
reader reads, priorzoo.distill.opening). The state is privileged: a diagnosis, never a prior.
"""

from __future__ import annotations

import argparse
import itertools
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from priorzoo.distill.data import load_episodes, split_episodes
from priorzoo.distill.idm import DIMS, actions_from_points, label_actions, load_idm, predict
from priorzoo.distill.opening import (
    CLOSED,
    OPENING,
    calibrate,
    gripper_from_opening,
    load_opening,
    pad_indices,
    read_gripper,
    rule_departures,
)
from priorzoo.distill.settings import IDMSettings, PolicySettings
from priorzoo.envs import MetaWorldEnv
from priorzoo.nets import IMAGE_SIZE, KeypointIDM
from priorzoo.priors.quality import EnvCache, quality_seed, rollout
from priorzoo.tasks import get_task


def clone(states: np.ndarray, actions: np.ndarray, epochs: int, seed: int) -> Callable[[np.ndarray], torch.Tensor]:
    """The trained MLP as a function of raw states (standardised inside)."""
    torch.manual_seed(seed)
    x, y = torch.from_numpy(states), torch.from_numpy(actions)
    mean, std = x.mean(0), x.std(0) + 1e-3
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 256), torch.nn.ReLU(), torch.nn.Linear(256, 256),
                              torch.nn.ReLU(), torch.nn.Linear(256, y.shape[1]), torch.nn.Tanh())  # fmt: skip
    opt = torch.optim.AdamW(net.parameters(), 5e-4, weight_decay=1e-4)  # the distilled policy's lr and decay
    for _ in range(epochs):
        for batch in torch.randperm(len(x)).split(256):
            loss = ((net((x[batch] - mean) / std) - y[batch]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    return lambda s: net((torch.as_tensor(s) - mean) / std)


def arm_features(points: np.ndarray, bodies: list[str]) -> np.ndarray:
    """(T, K, 2) where the keypoint IDM locates the arm's K bodies in each frame -> (T, 2K + 2):
    those positions, the image distance between the finger pads, and a constant."""
    right, left = pad_indices(bodies)
    pads = np.linalg.norm(points[:, right] - points[:, left], axis=1)
    ones = np.ones((len(points), 1))
    return np.concatenate([points.reshape(len(points), -1) / IMAGE_SIZE, pads[:, None] / 10, ones], 1)  # ~unit scales


def fit_opening(idm: KeypointIDM, data: Path, bodies: list[str], per_group: int = 3) -> tuple[np.ndarray, float]:
    """A ridge read-out of the state's finger opening from the located arm, fitted on the IDM's
    own training episodes (`per_group` per task and source of its training split: the states
    that supervise the IDM), and the threshold on it that best reproduces the state's rule there."""
    train, _ = split_episodes(load_episodes(data, ("noisy", "random")), IDMSettings.val_fraction)
    groups: dict[tuple[str, str], list] = {}
    for ep in train:
        groups.setdefault((ep.task, ep.source), []).append(ep)
    chosen = [ep for group in groups.values() for ep in group[:per_group]]
    x = np.concatenate([arm_features(predict(idm, ep.frames, fn=idm.locate), bodies) for ep in chosen])
    y = np.concatenate([ep.states[: len(ep.frames), OPENING] for ep in chosen])
    weights = np.linalg.solve(x.T @ x + 1e-3 * np.eye(x.shape[1]), x.T @ y)
    estimate = x @ weights
    closed = calibrate(estimate, y)
    rms, agree = np.sqrt(np.mean((estimate - y) ** 2)), np.mean((estimate < closed) == (y < CLOSED))
    print(f"opening read-out: fitted on {len(y)} frames of {len(chosen)} episodes of {data} (RMS {rms:.3f}); "
          f"closed below {closed:g}, agreeing with the state's rule on {agree:.1%} of them")  # fmt: skip
    return weights, closed


def disagreements(state: np.ndarray, read: np.ndarray, steps: list[int], source: str) -> str:
    """Where the gripper read from `source` departs from the one read from the state's opening."""
    d = rule_departures(state, read, steps)
    return (f"the gripper read from {source} against the state's: closes on {d['early']} of {d['approach']} steps "
            f"before the first close ({d['early'] / max(d['approach'], 1):.1%}), opens on {d['late']} of "
            f"{d['after']} after it ({d['late'] / max(d['after'], 1):.1%})")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="a data directory of `priorzoo distill data`")
    parser.add_argument("--task", required=True)
    parser.add_argument("--epochs", type=int, nargs="+", default=[16, 100])
    parser.add_argument("--episodes", type=int, default=20, help="quality-meter episodes")
    parser.add_argument("--idm", type=Path, help="also train on this IDM's pseudo-actions")
    parser.add_argument("--mixed", action="store_true",
                        help="with a keypoint --idm, also its arm (x, y, z) or the true arm with another gripper: "
                        "the true one, its own, or one read from the opening (the state's, or the located arm's)")  # fmt: skip
    parser.add_argument("--opening-data", type=Path, default=Path("runs/distill/data8"),
                        help="with --mixed: the IDM's training data, where the opening's read-out is fitted")  # fmt: skip
    parser.add_argument("--opening", type=Path,
                        help="with --mixed: also the gripper this opening reader (priorzoo distill opening) reads")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0],
                        help="the MLP's initialisation and batch order, one training each; the quality meter's "
                        "episodes stay its own (seed 0)")  # fmt: skip
    args = parser.parse_args()
    if args.mixed and not args.idm:
        parser.error("--mixed needs --idm PATH (the IDM whose labels it splits)")
    if args.opening and not args.mixed:
        parser.error("--opening is a row of --mixed: give --mixed --idm PATH too")
    torch.set_num_threads(1)
    videos = [ep for ep in load_episodes(args.data, ("noisy",)) if ep.task == args.task and ep.success.max() > 0.5]
    train, held = split_episodes(videos, PolicySettings.val_fraction)
    states = np.concatenate([ep.states[: ep.steps] for ep in train])
    labels = {"true actions": np.concatenate([ep.actions for ep in train])}
    if args.idm:
        idm, _ = load_idm(args.idm)
        if args.mixed and not isinstance(idm, KeypointIDM):
            parser.error(f"--mixed reads the finger pads a keypoint IDM locates; {args.idm} is not one")
        # a keypoint IDM's mixes all read where it locates the arm: each frame located once for all of them
        points = [predict(idm, ep.frames, fn=idm.locate) for ep in train] if args.mixed else []
        pseudo = np.concatenate([actions_from_points(idm, p) for p in points] if args.mixed else
                                [label_actions(idm, ep.frames) for ep in train])  # fmt: skip
        labels[f"pseudo-actions of {args.idm.name}"] = pseudo
        if args.mixed:  # an arm's x, y, z with another source's gripper
            true = labels["true actions"]
            read = np.concatenate([gripper_from_opening(ep.states[: ep.steps + 1, OPENING], CLOSED)
                                   for ep in train])[:, None]  # fmt: skip
            bodies = MetaWorldEnv(get_task(args.task), seed=0).arm_bodies
            weights, closed = fit_opening(idm, args.opening_data, bodies)
            located = np.concatenate([gripper_from_opening(arm_features(p, bodies) @ weights, closed)
                                      for p in points])[:, None]  # fmt: skip
            steps = [ep.steps for ep in train]
            print(disagreements(read[:, 0], located[:, 0], steps, "its located arm (a linear read-out)"))
            mixed = [(pseudo, located, "its x, y, z + the gripper read from its located arm")]
            if args.opening:  # the IDM's x, y, z and the rule's gripper on the opening the reader reads
                reader, reader_config = load_opening(args.opening)
                by_reader = np.concatenate([read_gripper(reader, reader_config, ep.frames, p)
                                            for ep, p in zip(train, points)])[:, None]  # fmt: skip
                print(disagreements(read[:, 0], by_reader[:, 0], steps, f"the opening {args.opening} reads"))
                mixed.append((pseudo, by_reader, f"its x, y, z + the gripper of the opening {args.opening} reads"))
            for arm, gripper, name in ((pseudo, true, "its x, y, z + the true gripper"),
                                       (true, pseudo, "the true x, y, z + its gripper"),
                                       (true, read, "the true x, y, z + the gripper read from the true opening"),
                                       (pseudo, read, "its x, y, z + the gripper read from the true opening"),
                                       *mixed):  # fmt: skip
                labels[name] = np.concatenate([arm[:, :-1], gripper[:, -1:]], 1)
    print(f"{args.task}: {len(train)} successful videos ({len(states)} steps) to train, {len(held)} held out")
    with EnvCache(0) as envs:
        env = envs.get(get_task(args.task), render=False)
        for (name, actions), epochs in itertools.product(labels.items(), args.epochs):
            errors, successes = [], []
            for seed in args.seeds:
                policy = clone(states, actions, epochs, seed)
                with torch.no_grad():
                    errors.append(np.concatenate([policy(ep.states[: ep.steps]).numpy() - ep.actions for ep in held]))
                    successes.append(np.mean([rollout(env, quality_seed(0, i), lambda o: policy(o["state"]).numpy(),
                                                      [], False).success.max() for i in range(args.episodes)]))  # fmt: skip
            mse = " / ".join(f"{v:.2f}" for v in (np.concatenate(errors) ** 2).mean(0))
            each = " ".join(f"{v:.2f}" for v in successes)
            print(f"  {name}, {epochs} epochs: held-out MSE to the true actions {'/'.join(DIMS)} {mse}; "
                  f"alone {np.mean(successes):.2f} ({args.episodes} episodes; seeds {each})")  # fmt: skip


if __name__ == "__main__":
    main()
