"""Typed run configuration. The pixel preset is the paper's (DrQ-v2's hyperparameters);
the state preset changes only what a CPU needs."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict, dataclass, field

from priorzoo.agent.drqv2 import AgentConfig
from priorzoo.agent.replay import RewardConfig
from priorzoo.checks import check_range, check_seed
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


# FAC's settings beyond DrQ-v2's, by preset. "paper" is the seed paper's FAC exactly (alpha 100,
# beta 1, no extension) and the pixel default; "cpu" is the state default, measured to learn on a
# CPU budget (reports/fac_cpu/README.md gives every difference and its numbers).
PRESETS: dict[str, dict[str, dict]] = {
    "paper": {"reward": {}, "agent": {}},
    "cpu": {"reward": {"alpha": 1.0}, "agent": {"prior_warmup": True, "prior_gate": True, "success_bc": 1.0}},
}


def default_preset(obs: str) -> str:
    return "cpu" if obs == "state" else "paper"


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
    # the first episode of every N-th evaluation (and of the last) as videos/frame_<F>.mp4; 0: none
    video_every: int = 1
    agent: AgentConfig = field(default_factory=AgentConfig)

    # fields that may change when a run is resumed (extend it, or watch it differently); a
    # bench's run_id leaves them out, so changing one never moves a run to another directory
    RESUMABLE = ("frames", "eval_every_frames", "checkpoint_every_frames", "video_every")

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


# `--set` keys -> (low, high, low excluded): the accepted range of each
SETTABLE: dict[str, tuple[float | None, float | None, bool]] = {
    "q_norm": (0, None, False), "prior_warmup": (0, 1, False), "prior_gate": (0, 1, False),
    "success_bc": (0, None, False), "reward_scale": (0, None, True),
    "lr": (0, None, True), "feature_dim": (1, None, False), "hidden_dim": (1, None, False),
    "critic_target_tau": (0, 1, True), "std_init": (0, None, False), "std_final": (0, None, False),
    "std_steps": (1, None, False), "stddev_clip": (0, None, False), "num_expl_steps": (0, None, False),
    "action_repeat": (1, None, False), "frame_stack": (1, None, False), "image_size": (16, None, False),
    "num_seed_frames": (0, None, False), "update_every_steps": (1, None, False), "batch_size": (1, None, False),
    "nstep": (1, None, False), "discount": (0, 1, False), "replay_capacity": (1, None, False),
}  # fmt: skip


def parse_settings(items: list[str] | tuple[str, ...]) -> dict:
    """`--set KEY=VALUE` pairs (hyperparameters the CLI has no option for) as typed overrides."""
    types = {f.name: f.type for f in (*dataclasses.fields(AgentConfig), *dataclasses.fields(TrainConfig))}
    types["reward_scale"] = "float"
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
        check_range(f"--set {key}", out[key], *SETTABLE[key])
        if types[key] == "bool":  # a switch: 0 or 1
            out[key] = bool(out[key])
    return out


def make_config(task: str, obs: str = "pixels", method: str = "fac", priors: tuple[str, ...] = (),
                alpha: float | None = None, beta: float | None = None, preset: str | None = None,
                **overrides) -> TrainConfig:  # fmt: skip
    """DrQ-v2's settings for `obs`, the method's priors and reward, FAC's `preset` (default: "cpu"
    for state, "paper" for pixels; baselines take none), then the user's overrides."""
    if obs not in OBS_MODES:
        raise unknown("observation mode", obs, OBS_MODES)
    if method not in METHODS:
        raise unknown("method", method, METHODS)
    if preset is not None and preset not in PRESETS:
        raise unknown("preset", preset, PRESETS)
    default_priors, reward = METHODS[method]
    specs = resolve_specs(priors, defaults=default_priors)
    agent = AgentConfig(obs=obs)
    if obs == "state":  # MLPs sized for a CPU; the exploration schedule of the state prototype
        agent = dataclasses.replace(agent, hidden_dim=256, std_steps=50_000)
    if method == "fac":
        chosen = PRESETS[preset or default_preset(obs)]
        agent = dataclasses.replace(agent, **chosen["agent"])
        reward = dataclasses.replace(reward, **chosen["reward"])
    if "reward_scale" in overrides:
        reward = dataclasses.replace(reward, scale=overrides.pop("reward_scale"))
    agent_fields = {f.name for f in dataclasses.fields(AgentConfig)}
    agent = dataclasses.replace(agent, **{k: v for k, v in overrides.items() if k in agent_fields})
    overrides = {k: v for k, v in overrides.items() if k not in agent_fields}
    if beta is not None:
        check_range("--beta", beta, 0)
        agent = dataclasses.replace(agent, beta=beta)
    if specs["policy"].name == "none":  # no policy prior: no pull toward one, nothing to act on
        agent = dataclasses.replace(agent, beta=0.0, prior_warmup=False, prior_gate=False)
    if alpha is not None:
        check_range("--alpha", alpha, 0)
        reward = dataclasses.replace(reward, alpha=alpha)
    for name in ("frames", "eval_every_frames", "eval_episodes", "batch_size"):  # the Python API's checks
        if name in overrides:
            check_range(f"--{name.replace('_', '-')}", overrides[name], 1)
    if "seed" in overrides:
        check_seed("--seed", overrides["seed"])
    if "video_every" in overrides:
        check_range("--video-every", overrides["video_every"], 0)
    return TrainConfig(task=task, obs=obs, method=method, agent=agent, reward=reward,
                       priors={k: str(s) for k, s in specs.items()}, **overrides)  # fmt: skip
