"""Perfect perception: the distilled policy's videos cloned on the privileged state instead of pixels.

    python benchmarks/state_bc.py --data runs/distill/grasp2 --task bin-picking --epochs 16 100

Trains an MLP (39 -> 256 -> 256 -> 4, tanh; inputs standardised) by regression on the true
actions of a data directory's noisy-expert videos of one task that succeed, 80% of them (the
same kind of split as `priorzoo distill policy`, whole videos), and runs it alone on the quality
meter's episodes. `--idm PATH` also trains it on that IDM's pseudo-actions of the same videos:
what the labels cost when perception is perfect. Beside the image learner's numbers on the same
videos (`distill policy --labels true --successful-only`, reports/learned_priors/
policy_diagnosis.md), it says whether the videos hold enough to learn the task when perception
is perfect: if the state learner succeeds where the image learner does not, the image learner is
what to improve, not the data. The state is privileged: a diagnosis, never a prior.
"""

from __future__ import annotations

import argparse
import itertools
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from priorzoo.distill.data import load_episodes
from priorzoo.distill.idm import DIMS, label_actions, load_idm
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="a data directory of `priorzoo distill data`")
    parser.add_argument("--task", required=True)
    parser.add_argument("--epochs", type=int, nargs="+", default=[16, 100])
    parser.add_argument("--episodes", type=int, default=20, help="quality-meter episodes")
    parser.add_argument("--idm", type=Path, help="also train on this IDM's pseudo-actions")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    videos = [ep for ep in load_episodes(args.data, ("noisy",)) if ep.task == args.task and ep.success.max() > 0.5]
    order = np.random.default_rng(args.seed).permutation(len(videos))
    cut = int(0.8 * len(videos))
    train, held = [videos[i] for i in order[:cut]], [videos[i] for i in order[cut:]]
    states = np.concatenate([ep.states[: ep.steps] for ep in train])
    labels = {"true actions": np.concatenate([ep.actions for ep in train])}
    if args.idm:
        idm, _ = load_idm(args.idm)
        labels[f"pseudo-actions of {args.idm.name}"] = np.concatenate([label_actions(idm, ep.frames) for ep in train])
    print(f"{args.task}: {len(train)} successful videos ({len(states)} steps) to train, {len(held)} held out")
    with EnvCache(args.seed) as envs:
        env = envs.get(get_task(args.task), render=False)
        for (name, actions), epochs in itertools.product(labels.items(), args.epochs):
            policy = clone(states, actions, epochs, args.seed)
            with torch.no_grad():
                err = np.concatenate([policy(ep.states[: ep.steps]).numpy() - ep.actions for ep in held])
                success = np.mean([rollout(env, quality_seed(args.seed, i), lambda o: policy(o["state"]).numpy(),
                                           [], False).success.max() for i in range(args.episodes)])  # fmt: skip
            mse = " / ".join(f"{v:.2f}" for v in (err**2).mean(0))
            print(f"  {name}, {epochs} epochs: held-out MSE to the true actions {'/'.join(DIMS)} {mse}; "
                  f"alone {success:.2f} ({args.episodes} episodes)")  # fmt: skip


if __name__ == "__main__":
    main()
