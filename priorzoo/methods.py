"""Methods `priorzoo train --method NAME` runs: an agent (priorzoo.agent), the priors it uses
unless told otherwise, its reward and its presets. A new algorithm is an agent module and one
`register_method` here (or in the user's own code, before `make_config`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from priorzoo.agent import agent_entry
from priorzoo.errors import UsageError, unknown
from priorzoo.priors.set import DEFAULT_SPECS
from priorzoo.replay import RewardConfig

NO_PRIORS = {"policy": "none", "value": "none", "success": "none"}


@dataclass(frozen=True)
class Method:
    name: str
    agent: str  # a name in priorzoo.agent.AGENTS
    help: str
    priors: dict[str, str]  # kind -> the spec used unless the user names another
    reward: RewardConfig
    # FAC-style: the suite's and the user's `--prior`s apply (a baseline keeps its own priors)
    takes_priors: bool = True
    # name -> {"reward": RewardConfig changes, "agent": agent config changes}
    presets: dict[str, dict[str, dict]] = field(default_factory=dict)
    default_preset: dict[str, str] = field(default_factory=dict)  # obs mode -> preset


METHODS: dict[str, Method] = {}


def register_method(method: Method) -> Method:
    agent_entry(method.agent)  # a typo in the agent's name fails here, at registration
    if method.name in METHODS:
        raise ValueError(f"method '{method.name}' is registered twice")
    METHODS[method.name] = method
    return method


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise unknown("method", name, METHODS)
    return METHODS[name]


def preset_of(method: Method, preset: str | None, obs: str) -> dict[str, dict]:
    """The changes of `preset` (None: the method's default for `obs`; none if it has no presets)."""
    if preset is None:
        preset = method.default_preset.get(obs)
        return method.presets[preset] if preset else {}
    if not method.presets:
        raise UsageError(f"method '{method.name}' has no presets (--preset {preset}); methods with presets: "
                         + ", ".join(sorted(m.name for m in METHODS.values() if m.presets)))  # fmt: skip
    if preset not in method.presets:
        raise unknown("preset", preset, method.presets, where=f"of method '{method.name}'")
    return method.presets[preset]


# FAC's settings beyond DrQ-v2's, by preset. "paper" is the seed paper's FAC exactly (alpha 100,
# beta 1, no extension) and the pixel default; "cpu" is the state default, measured to learn on a
# CPU budget (reports/fac_cpu/README.md gives every difference and its numbers).
PRESETS: dict[str, dict[str, dict]] = {
    "paper": {"reward": {}, "agent": {}},
    "cpu": {"reward": {"alpha": 1.0}, "agent": {"prior_warmup": True, "prior_gate": True, "success_bc": 1.0}},
}

register_method(Method("fac", "drqv2", "FAC: DrQ-v2 + the priors (the paper's method)", DEFAULT_SPECS,
                       RewardConfig("priors", alpha=100.0), presets=PRESETS,
                       default_preset={"state": "cpu", "pixels": "paper"}))  # fmt: skip
# the paper's baselines: DrQ-v2 with Meta-World's dense reward, and with the 0/1 success only
register_method(Method("drqv2", "drqv2", "DrQ-v2, Meta-World's dense reward", NO_PRIORS, RewardConfig("dense"),
                       takes_priors=False))  # fmt: skip
register_method(Method("drqv2-success", "drqv2", "DrQ-v2, the 0/1 success as its only reward",
                       {**NO_PRIORS, "success": "env"}, RewardConfig("priors", alpha=1.0), takes_priors=False))  # fmt: skip
register_method(Method("sac-fac", "sac", "SAC + the priors (state only)", DEFAULT_SPECS,
                       RewardConfig("priors", alpha=1.0)))  # fmt: skip
