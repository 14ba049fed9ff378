"""Typed run configuration. The pixel preset is the paper's (DrQ-v2's hyperparameters);
the state preset changes only what a CPU needs."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict, dataclass, field

from priorzoo.agent.drqv2 import AgentConfig
from priorzoo.agent.replay import RewardConfig
from priorzoo.errors import UsageError, unknown
from priorzoo.priors.set import DEFAULT_SPECS, resolve_specs

OBS_MODES = ("state", "pixels")

# method -> (the priors it uses unless overridden, its reward)
METHODS: dict[str, tuple[dict[str, str], RewardConfig]] = {
    "fac": (DEFAULT_SPECS, RewardConfig("priors", alpha=100.0)),
    # the paper's baselines: DrQ-v2 with Meta-World's dense reward, and with the 0/1 success only
    "drqv2": ({"policy": "none", "value": "none", "success": "none"}, RewardConfig("dense")),
    "drqv2-success": ({"policy": "none", "value": "none", "success": "env"}, RewardConfig("priors", alpha=1.0)),
}


@dataclass
class TrainConfig:
    task: str
    obs: str = "pixels"
    method: str = "fac"
    frames: int = 1_000_000
    seed: int = 1
    priors: dict[str, str] = field(default_factory=dict)  # kind -> resolved spec
    reward: RewardConfig = field(default_factory=RewardConfig)
    action_repeat: int = 2
    frame_stack: int = 3
    image_size: int = 84
    layout: str = "random"
    num_seed_frames: int = 4000
    update_every_steps: int = 2
    batch_size: int = 256
    nstep: int = 3
    discount: float = 0.99
    replay_capacity: int = 1_000_000  # transitions
    eval_every_frames: int = 10_000
    eval_episodes: int = 20
    checkpoint_every_frames: int = 10_000
    agent: AgentConfig = field(default_factory=AgentConfig)

    # fields that may change when a run is resumed (extend it, or watch it differently)
    RESUMABLE = ("frames", "eval_every_frames", "checkpoint_every_frames")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        d["reward"] = RewardConfig(**d["reward"])
        d["agent"] = AgentConfig(**d["agent"])
        return cls(**d)

    def differences(self, other: TrainConfig) -> list[str]:
        a, b = _flat(self.to_dict()), _flat(other.to_dict())
        return [f"{k}: {a.get(k)!r} vs {b.get(k)!r}" for k in sorted(set(a) | set(b))
                if a.get(k) != b.get(k) and k not in self.RESUMABLE]  # fmt: skip

    def dumps(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


SETTABLE = ("lr", "feature_dim", "hidden_dim", "critic_target_tau", "std_init", "std_final", "std_steps",
            "stddev_clip", "num_expl_steps", "action_repeat", "frame_stack", "image_size", "num_seed_frames",
            "update_every_steps", "batch_size", "nstep", "discount", "replay_capacity")  # fmt: skip


def parse_settings(items: list[str] | tuple[str, ...]) -> dict:
    """`--set KEY=VALUE` pairs (hyperparameters the CLI has no option for) as typed overrides."""
    types = {f.name: f.type for f in (*dataclasses.fields(AgentConfig), *dataclasses.fields(TrainConfig))}
    out = {}
    for item in items:
        key, eq, text = item.partition("=")
        if not eq:
            raise UsageError(f"bad --set '{item}': expected KEY=VALUE, e.g. lr=3e-4")
        if key not in SETTABLE:
            raise unknown("--set key", key, SETTABLE)
        cast = float if types[key] == "float" else int
        try:
            out[key] = cast(text)
        except ValueError:
            raise UsageError(f"bad --set '{item}': '{text}' is not a{'' if cast is int else ' real'} number") from None
    return out


def make_config(task: str, obs: str = "pixels", method: str = "fac", priors: tuple[str, ...] = (),
                alpha: float | None = None, beta: float | None = None, **overrides) -> TrainConfig:  # fmt: skip
    """The preset for `obs`, the method's priors and reward, then the user's overrides."""
    if obs not in OBS_MODES:
        raise unknown("observation mode", obs, OBS_MODES)
    if method not in METHODS:
        raise unknown("method", method, METHODS)
    default_priors, reward = METHODS[method]
    specs = resolve_specs(priors, defaults=default_priors)
    agent = AgentConfig(obs=obs)
    if obs == "state":  # MLPs sized for a CPU; the exploration schedule of the state prototype
        agent = dataclasses.replace(agent, hidden_dim=256, std_steps=50_000)
    agent_fields = {f.name for f in dataclasses.fields(AgentConfig)}
    agent = dataclasses.replace(agent, **{k: v for k, v in overrides.items() if k in agent_fields})
    overrides = {k: v for k, v in overrides.items() if k not in agent_fields}
    if beta is not None:
        agent = dataclasses.replace(agent, beta=beta)
    if specs["policy"].name == "none":
        agent = dataclasses.replace(agent, beta=0.0)  # no policy prior, no pull toward one
    if alpha is not None:
        reward = dataclasses.replace(reward, alpha=alpha)
    for name in ("frames", "eval_every_frames", "eval_episodes", "batch_size"):
        if name in overrides and overrides[name] <= 0:
            raise UsageError(f"--{name.replace('_', '-')} must be positive, got {overrides[name]}")
    return TrainConfig(task=task, obs=obs, method=method, agent=agent, reward=reward,
                       priors={k: str(s) for k, s in specs.items()}, **overrides)  # fmt: skip
