"""What the trainer asks of an agent, and the registry it finds agents in.

The trainer knows an agent only through `Agent` below and `make_agent(name, ...)`; a new
algorithm is one module with one `@register_agent` (and a method in `priorzoo.methods` that
names it). This package imports nothing else of priorzoo, so an agent can be read, tested and
reused alone.

An agent trains G members side by side (G = 1 for a run alone; `seeds` gives each its own seed
and random numbers), so every input and output carries the member dimension first. The batch
`update` receives (`Batch`: one `priorzoo.replay.Replay.sample` per member, stacked; every
tensor on the CPU, dimensions (G, B, ...)):

    obs           (G, B, *obs_shape)  float32 state, or uint8 stacked frames (pixels)
    action        (G, B, A)           the action taken at obs, in [-1, 1]
    reward        (G, B, 1)           the n-step discounted sum of rewards after it
    discount      (G, B, 1)           gamma ** n: the weight of the bootstrap at next_obs
    next_obs      (G, B, *obs_shape)  the observation n agent steps later
    prior_action  (G, B, A)           the policy prior's action M_pi(obs) (zeros without one)
    succeeded     (G, B, 1)           1.0 where the success prior fired somewhere in that episode
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

Batch = dict[str, torch.Tensor]  # obs, action, reward, discount, next_obs, prior_action, succeeded (priorzoo.replay)


class Agent(Protocol):
    """G actor-critics the trainer can drive, checkpoint and resume, one per member."""

    members: int  # G
    device: torch.device  # where its networks and generators live (priorzoo.agent.device)

    @property
    def acts_on_prior(self) -> bool:
        """Whether training-time `act` reads `prior_action` (the trainer then asks the policy
        prior at every step; otherwise once per finished episode, batched)."""

    def act(self, obs: np.ndarray, step: int, eval_mode: bool,
            prior_action: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """One action in [-1, 1]^A per member for one observation each, obs (G, *obs_shape):
        returns (actions (G, A), whether each was the policy prior's (G,) bool, logged as
        prior_acts). `step` counts agent steps (schedules); `prior_action`: (G, A)."""

    def update(self, batch: Batch, step: int) -> list[dict[str, float]]:
        """One optimisation step of every member on its own batch. Returns each member's metrics;
        the trainer logs `critic_loss`, `q` and `prior_gap` (||a - M_pi(s)||^2) when present."""

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """V(s) of a one-member agent for a batch of observations (B, ...), shape (B,): what
        `value=oracle@RUN` reads."""

    def state_dict(self, member: int = 0) -> dict:
        """Everything to resume one member exactly (networks and optimisers), the same whatever
        G is: tensors and plain values only, so the trainer's checkpoint loads with
        `torch.load(weights_only=True)`."""

    def load_state_dict(self, state: dict, member: int = 0) -> None:
        """Strict: a state of another shape or with other parts raises ValueError or RuntimeError."""

    def rng_state(self, member: int = 0) -> torch.Tensor:
        """The state of the member's random number generator (checkpointed with it)."""

    def set_rng_state(self, state: torch.Tensor, member: int = 0) -> None: ...


@dataclass(frozen=True)
class AgentEntry:
    name: str
    build: Callable[..., Agent]  # (config, obs_shape, action_dim, seeds) -> agent
    config: type  # a dataclass with at least `obs` ("state" or "pixels") and `device`
    state: dict[str, Any]  # config changes for `obs="state"`: what a CPU needs
    settable: dict[str, tuple[float | None, float | None, bool]]  # `--set` key -> (low, high, low excluded)
    observations: tuple[str, ...]  # the observation modes it supports


AGENTS: dict[str, AgentEntry] = {}


def register_agent(name: str, config: type, state: dict[str, Any] | None = None,
                   settable: dict[str, tuple[float | None, float | None, bool]] | None = None,
                   observations: tuple[str, ...] = ("state", "pixels")):  # fmt: skip
    """Class decorator: `@register_agent("drqv2", config=AgentConfig)` makes the class buildable by
    name. `settable` lists the config fields `--set` may change, with their accepted ranges."""
    if not dataclasses.is_dataclass(config) or not {"obs", "device"} <= {f.name for f in dataclasses.fields(config)}:
        raise TypeError(f"agent '{name}': its config must be a dataclass with fields 'obs' and 'device'")

    def add(cls):
        if name in AGENTS:
            raise ValueError(f"agent '{name}' is registered twice ({AGENTS[name].build.__module__}, {cls.__module__})")
        AGENTS[name] = AgentEntry(name, cls, config, dict(state or {}), dict(settable or {}), tuple(observations))
        return cls

    return add


def agent_entry(name: str) -> AgentEntry:
    if name not in AGENTS:
        raise KeyError(f"unknown agent '{name}'; registered: {', '.join(sorted(AGENTS))}")
    return AGENTS[name]


def make_agent(name: str, cfg: Any, obs_shape: tuple[int, ...], action_dim: int, seeds: tuple[int, ...] = (0,)) -> Agent:
    """An agent of `len(seeds)` members, member i seeded with seeds[i]."""
    return agent_entry(name).build(cfg, obs_shape, action_dim, tuple(seeds))
