"""Success priors that need no training: ground truth, and ground truth with chosen error rates."""

from __future__ import annotations

import numpy as np

from priorzoo.priors.base import Obs, SeededPrior, SuccessPrior
from priorzoo.priors.registry import Param, register_prior
from priorzoo.tasks import Task


@register_prior("success", "env", "the environment's ground-truth success flag")
class EnvSuccess(SuccessPrior):
    needs = frozenset({"success"})

    def __call__(self, obs: Obs) -> np.ndarray:
        return np.asarray(obs["success"], dtype=np.float32)


@register_prior(
    "success",
    "noisy",
    "ground truth flipped with FP% false positives and FN% false negatives "
    "(the paper's classifier: noisy-1.7-9.9)",
    params=(Param("fp", 0, 100, 1.7, "%"), Param("fn", 0, 100, 9.9, "%")),
)
class NoisySuccess(SeededPrior, SuccessPrior):
    needs = frozenset({"success"})

    def __init__(self, task: Task, seed: int, fp: float, fn: float) -> None:
        super().__init__(task, seed)
        self.fp, self.fn = fp / 100.0, fn / 100.0

    def __call__(self, obs: Obs) -> np.ndarray:
        truth = np.asarray(obs["success"]) > 0.5
        flip = self.rng.random(len(truth)) < np.where(truth, self.fn, self.fp)
        return (truth ^ flip).astype(np.float32)
