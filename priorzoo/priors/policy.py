"""Policy priors that need no training: the scripted expert and its degraded versions."""

from __future__ import annotations

import importlib
import warnings

import numpy as np

from priorzoo.errors import UsageError
from priorzoo.priors.base import Obs, PolicyPrior, SeededPrior
from priorzoo.priors.registry import Param, register_prior
from priorzoo.tasks import Task

DEAD_ZONE = 1 / 3  # |a_i| below this discretizes to 0, otherwise to sign(a_i)

# Meta-World's scripted policies warn on every large action; we clip to [-1, 1] ourselves.
warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high", category=UserWarning)


def discretize(actions: np.ndarray, dead_zone: float = DEAD_ZONE) -> np.ndarray:
    """Map each action dimension to {-1, 0, +1}: the paper's 'rough directional information'."""
    return (np.sign(actions) * (np.abs(actions) >= dead_zone)).astype(np.float32)


def scripted_policy(task: Task):
    """Meta-World's scripted policy for a task, e.g. SawyerDrawerOpenV3Policy."""
    camel = "".join(part.capitalize() for part in task.name.split("-"))
    module = importlib.import_module(f"metaworld.policies.sawyer_{task.name.replace('-', '_')}_v3_policy")
    try:
        return getattr(module, f"Sawyer{camel}V3Policy")()
    except AttributeError:
        raise UsageError(f"Meta-World has no scripted policy for task '{task.name}'") from None


@register_prior("policy", "expert", "Meta-World's scripted expert for the task (an oracle)")
class ExpertPolicy(PolicyPrior):
    needs = frozenset({"state"})

    def __init__(self, task: Task, seed: int) -> None:
        super().__init__(task, seed)
        self.policy = scripted_policy(task)

    def __call__(self, obs: Obs) -> np.ndarray:
        states = np.asarray(obs["state"], dtype=np.float64)
        actions = np.stack([self.policy.get_action(s) for s in states])
        return np.clip(actions, -1.0, 1.0).astype(np.float32)


class WrappedPolicy(SeededPrior, PolicyPrior):
    """A policy prior that degrades a base policy prior with its own seeded noise."""

    def __init__(self, task: Task, seed: int, base: PolicyPrior) -> None:
        super().__init__(task, seed)
        self.base = base
        self.needs = base.needs

    def state_dict(self) -> dict:
        return {**super().state_dict(), "base": self.base.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.base.load_state_dict(state["base"])

    def begin_episode(self, env, episode_seed: int) -> None:
        self.base.begin_episode(env, episode_seed)


@register_prior(
    "policy",
    "discretized",
    "base policy discretized to {-1,0,+1} per dim (dead zone |a|<1/3), then replaced by "
    "uniform noise on [-1,1]^4 with probability NOISE% per step",
    params=(Param("noise", 0, 100, 0, "%"),),
    wraps=True,
)
class DiscretizedPolicy(WrappedPolicy):
    def __init__(self, task: Task, seed: int, noise: float, base: PolicyPrior) -> None:
        super().__init__(task, seed, base)
        self.p = noise / 100.0

    def __call__(self, obs: Obs) -> np.ndarray:
        actions = discretize(self.base(obs))
        replace = self.rng.random(len(actions)) < self.p
        noise = self.rng.uniform(-1.0, 1.0, actions.shape).astype(np.float32)
        return np.where(replace[:, None], noise, actions)


@register_prior(
    "policy",
    "gaussian",
    "base policy plus Gaussian noise of std STD/100 per dimension, clipped to [-1,1]",
    params=(Param("std", 0, 100, 30, "/100"),),
    wraps=True,
)
class GaussianPolicy(WrappedPolicy):
    def __init__(self, task: Task, seed: int, std: float, base: PolicyPrior) -> None:
        super().__init__(task, seed, base)
        self.std = std / 100.0

    def __call__(self, obs: Obs) -> np.ndarray:
        actions = self.base(obs)
        noise = self.rng.normal(0.0, self.std, actions.shape).astype(np.float32)
        return np.clip(actions + noise, -1.0, 1.0)
