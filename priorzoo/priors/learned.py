"""Priors learned here from rendered data (priorzoo.distill), loaded from checkpoint folders.

- `policy=distilled@PATH`: the distilled policy M_pi(o | T), frames -> actions (tanh);
  also the base of the degraded versions, e.g. `policy=discretized-20:distilled@PATH`;
- `success=classifier@PATH`: the success classifier M_R(o | T), success when its probability
  exceeds the threshold chosen on held-out data (the checkpoint's `arch.threshold`);
- `value=vip-indomain@PATH`: -||phi(o) - phi(g)|| with an in-domain VIP encoder phi and the
  episode's goal image (GoalImageValue);
- `value=progress@PATH`: the same value, phi trained to regress the fraction of a video left.

PATH is a checkpoint folder (priorzoo.checkpoint) or `hf:ORG/NAME@REV`; weights load strictly.
Without `@PATH` each loads the CPU-size checkpoint shipped in the repository's `priorzoo/shipped/`
(model cards in `model_cards/`), so `policy=distilled` works offline on a fresh clone.
The networks read one 84x84 RGB frame; the task one-hot of the first two follows the order of
the checkpoint's `tasks`, and a task it was not trained for is refused.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from priorzoo.errors import UsageError
from priorzoo.nets import IMAGE_SIZE, network_of
from priorzoo.priors.base import Obs, PolicyPrior, SuccessPrior
from priorzoo.priors.registry import register_prior
from priorzoo.priors.vip import GoalImageValue
from priorzoo.tasks import Task


def frames_tensor(obs: Obs, who: str) -> torch.Tensor:
    frames = np.asarray(obs["frame"], dtype=np.uint8)
    if frames.shape[-2:] != (IMAGE_SIZE, IMAGE_SIZE):
        raise UsageError(f"{who} reads {IMAGE_SIZE}x{IMAGE_SIZE} frames, got {frames.shape[-2]}x{frames.shape[-1]}")
    return torch.as_tensor(np.ascontiguousarray(frames))


def load_checkpoint(source: Path, kind: str, name: str) -> tuple[torch.nn.Module, dict]:
    # imported here: priorzoo.checkpoint imports priorzoo.priors, which imports this module
    from priorzoo.checkpoint import load_prior_checkpoint

    net, config = load_prior_checkpoint(source, kind, name, network_of)
    # inference only: channels_last convolutions are ~15% faster on CPU, the outputs equal to ~1e-7
    return net.eval().to(memory_format=torch.channels_last), config


class TaskConditionedPrior:
    """Loads a task-conditioned network and remembers this task's one-hot index."""

    device = torch.device("cpu")  # where the network is (Prior.to moves it)

    def to(self, device: torch.device) -> TaskConditionedPrior:
        self.net.to(device)
        self.device = device
        return self

    def load(self, source: Path, kind: str, name: str, task: Task) -> dict:
        from priorzoo.checkpoint import require_task

        self.net, config = load_checkpoint(source, kind, name)
        self.spec_name = f"{kind}={name}"
        require_task(config, task.name, f"checkpoint '{source}'")
        self.task_id = config["tasks"].index(task.name)
        return config

    def outputs(self, obs: Obs) -> torch.Tensor:
        frames = frames_tensor(obs, self.spec_name).to(self.device)
        with torch.no_grad():
            return self.net(frames, torch.full((len(frames),), self.task_id, device=self.device)).float().cpu()


@register_prior(
    "policy", "distilled", "a policy distilled from task videos labelled by an inverse dynamics model "
    "(priorzoo distill policy)", checkpoint=True, shipped="distilled-cpu", needs={"frame"},
)  # fmt: skip
class DistilledPolicy(TaskConditionedPrior, PolicyPrior):
    def __init__(self, task: Task, seed: int, source: Path) -> None:
        super().__init__(task, seed)
        self.load(source, "policy", "distilled", task)

    def __call__(self, obs: Obs) -> np.ndarray:
        return torch.tanh(self.outputs(obs)).numpy()


@register_prior(
    "success", "classifier", "a success classifier on frames, trained on ground-truth success "
    "(priorzoo distill success)", checkpoint=True, shipped="success-classifier-cpu", needs={"frame"},
)  # fmt: skip
class ClassifierSuccess(TaskConditionedPrior, SuccessPrior):
    def __init__(self, task: Task, seed: int, source: Path) -> None:
        super().__init__(task, seed)
        self.threshold = float(self.load(source, "success", "classifier", task)["arch"]["threshold"])

    def __call__(self, obs: Obs) -> np.ndarray:
        return (torch.sigmoid(self.outputs(obs)[:, 0]) > self.threshold).numpy().astype(np.float32)


class GoalEmbeddingValue(GoalImageValue):
    """A GoalImageValue whose encoder is a checkpoint of this kind's `name` (84x84 frames)."""

    name: str

    def __init__(self, task: Task, seed: int, source: Path) -> None:
        encoder, _ = load_checkpoint(source, "value", self.name)
        super().__init__(task, seed, encoder)

    def begin_episode(self, env, episode_seed: int) -> None:
        if env.renders and env.image_size != IMAGE_SIZE:
            raise UsageError(f"value={self.name} reads {IMAGE_SIZE}x{IMAGE_SIZE} frames; "
                             f"the env renders {env.image_size}")
        super().begin_episode(env, episode_seed)


@register_prior(
    "value", "vip-indomain", "in-domain VIP goal distance -||phi(o)-phi(g)|| (a small encoder trained "
    "here, priorzoo distill vip), g = the scripted expert's first success frame", checkpoint=True, shipped="vip-indomain-cpu", needs={"frame"},
)  # fmt: skip
class InDomainVIPValue(GoalEmbeddingValue):
    name = "vip-indomain"


@register_prior(
    "value", "progress", "goal distance -||phi(o)-phi(g)|| trained to regress the fraction of a task video "
    "left (priorzoo distill progress), g = the scripted expert's first success frame", checkpoint=True,
    shipped="progress-cpu", needs={"frame"},
)  # fmt: skip
class ProgressValue(GoalEmbeddingValue):
    name = "progress"
