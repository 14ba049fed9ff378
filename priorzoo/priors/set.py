"""The three priors of one run, evaluated together once per observation."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
import torch

from priorzoo.agent.device import AUTO
from priorzoo.errors import UsageError
from priorzoo.priors.base import KINDS, Obs, Prior
from priorzoo.priors.registry import build_prior, local_checkpoint, needs_of, validate
from priorzoo.priors.spec import PriorSpec, parse_spec
from priorzoo.tasks import Task

# What a run uses for a kind the user does not name: the paper's full FAC, with the priors
# learned by this repository's pipelines (shipped in priorzoo/shipped/) and, as in the paper's main
# results, the environment's ground-truth success (`success=classifier` for the learned one). The
# value is the progress objective, not the paper's VIP: on frames alone it orders expert progress
# at Spearman 0.99 against the in-domain VIP's 0.69 (reports/learned_priors/side_by_side.md);
# the paper's objective is `value=vip-indomain` (or `value=vip@PATH`, the official weights).
DEFAULT_SPECS = {"policy": "distilled", "value": "progress", "success": "env"}
OUTPUT_KEYS = {"policy": "prior_action", "value": "prior_value", "success": "prior_success"}  # replay fields


def resolve_specs(overrides: Iterable[str | PriorSpec] = (), defaults: Mapping[str, str] | None = None
                  ) -> dict[str, PriorSpec]:  # fmt: skip
    """Defaults overridden by `KIND=...` specs (text is parsed here, parsed specs are taken as they
    are), all validated; naming a kind twice is an error. Nothing is resolved (`validate`)."""
    specs = {k: parse_spec(f"{k}={v}") for k, v in (defaults or DEFAULT_SPECS).items()}
    seen: set[str] = set()
    for given in overrides:
        spec = parse_spec(given) if isinstance(given, str) else given
        if spec.kind in seen:
            raise UsageError(f"prior kind '{spec.kind}' given twice ('{given}')")
        seen.add(spec.kind)
        specs[spec.kind] = spec
    for spec in specs.values():
        validate(spec)
    return specs


def checkpoint_weights(specs: dict[str, PriorSpec]) -> dict[str, dict[str, str]]:
    """kind -> the weight hashes of the local checkpoint each prior loads (none: left out)."""
    from priorzoo.checkpoint import weight_hashes  # it imports priors.base: not at module level

    return {kind: weight_hashes(path) for kind, spec in specs.items() if (path := local_checkpoint(spec)) is not None}


@dataclass
class PriorSet:
    policy: Prior | None
    value: Prior | None
    success: Prior | None
    weights: dict[str, dict[str, str]] = field(default_factory=dict)  # checkpoint_weights of its specs

    @classmethod
    def build(cls, specs: dict[str, PriorSpec], task: Task, seed: int, device: str | torch.device = AUTO) -> PriorSet:
        """The run's priors, their networks on the run's `device`."""
        return cls(*(build_prior(specs[k], task, seed, device) for k in KINDS), weights=checkpoint_weights(specs))

    @staticmethod
    def needs(specs: dict[str, PriorSpec]) -> frozenset[str]:
        return frozenset().union(*(needs_of(s) for s in specs.values()))

    def items(self) -> list[tuple[str, Prior]]:
        return [(k, p) for k, p in zip(KINDS, (self.policy, self.value, self.success)) if p]

    def __call__(self, obs: Obs, kinds: tuple[str, ...] = KINDS) -> dict[str, np.ndarray]:
        """Batched outputs of the priors of `kinds`; one switched off contributes zeros (its FAC
        term is off too)."""
        n = len(next(iter(obs.values())))
        shapes = {"policy": (n, 4), "value": (n,), "success": (n,)}
        out = {OUTPUT_KEYS[k]: np.zeros(shapes[k], np.float32) for k in kinds}
        for kind, prior in self.items():
            if kind in kinds:
                out[OUTPUT_KEYS[kind]] = np.asarray(prior(obs), np.float32).reshape(shapes[kind])
        return out

    def begin_episode(self, env, episode_seed: int) -> None:
        for _, prior in self.items():
            prior.begin_episode(env, episode_seed)

    def state_dict(self) -> dict:
        return {**{k: p.state_dict() for k, p in self.items()}, "weights": self.weights}

    def load_state_dict(self, state: dict) -> None:
        """Refuses a state saved with other checkpoint weights (a checkpoint retrained or replaced
        under a run): its outputs would not continue the run's. States saved before the weights
        were recorded are not checked."""
        from priorzoo.checkpoint import checkpoints_change

        recorded = state.get("weights")
        if recorded is not None and (change := checkpoints_change(recorded, self.weights)):
            raise UsageError(f"{change}; restore it to resume, or start afresh in a new --out")
        for k, p in self.items():
            p.load_state_dict(state[k])
