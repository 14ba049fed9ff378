"""A trained run read back: its agent rebuilt from a run directory, and the oracle value prior.

`read_run(RUN)` checks a `priorzoo train` run directory and reads its config; `load_agent(RUN)`
rebuilds its agent (of any registered method) on the CPU, loaded strictly and safely. Both need
the run config and the methods, so they sit at the config layer, above the prior zoo: the
registry loads this module by name (`registry.BUILTIN_PLUGINS`) to register `value=oracle`.

`value=oracle-SCALE@SOURCE` reads a trained state agent and returns `min_k Q_k(s, pi(s))`
rescaled to [0, SCALE]: 0 at the 1st and SCALE at the 99th percentile of the agent's own values
over its last replay episodes, clipped. The raw Q of a FAC agent (alpha = 100) reaches
thousands; the rescaling keeps the shaping term on a fixed, documented scale whatever reward the
oracle agent was trained with. SOURCE is either a run directory of `priorzoo train --obs state`
or what `priorzoo export-oracle` makes of one: config.json, the actor and critic in
oracle.safetensors (~1 MB, no optimiser or replay) and the calibration in oracle.json, small
enough to commit beside a benchmark.

Two values compared in a figure should differ in what they order, not in their scale (the claims'
`matched_values` rule). `export-oracle SOURCE --span S` (SOURCE: a run or an exported oracle)
keeps the 1st-percentile point and moves the upper one so that `value=oracle@OUT` (scale 10)
rises by S on average from start to goal along the value meter's expert episodes (the span
`priors eval` reports as value_goal - value_start): e.g. the span of the learned value it is
compared with on that task.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch

from priorzoo.agent import Agent, group, make_agent
from priorzoo.checks import writable_dir
from priorzoo.config import TrainConfig
from priorzoo.envs import ACTION_DIM
from priorzoo.errors import UsageError
from priorzoo.files import atomic_write, save_tensors, torch_file_format
from priorzoo.methods import get_method
from priorzoo.priors.base import Obs, ValuePrior
from priorzoo.priors.registry import Param, register_prior
from priorzoo.rundir import CHECKPOINT, CONFIG, REPLAY, obs_shape
from priorzoo.tasks import Task

CALIBRATION_EPISODES = 100
ORACLE_SCALE = 10.0  # value=oracle's default SCALE, at which --span is measured
ORACLE_META, ORACLE_WEIGHTS = "oracle.json", "oracle.safetensors"
ORACLE_PARTS = ("actor", "critic")  # what min_k Q_k(s, pi(s)) reads


# ---- a run directory read back ------------------------------------------------------------
def read_run(run_dir: Path) -> tuple[TrainConfig, Path]:
    """(its TrainConfig, its checkpoint file) of a `priorzoo train` run directory, checked."""
    cfg_path, ckpt_path = Path(run_dir) / CONFIG, Path(run_dir) / CHECKPOINT
    if missing := [p.name for p in (cfg_path, ckpt_path) if not p.is_file()]:
        raise UsageError(f"'{run_dir}' is not a run directory of `priorzoo train` (no {' and no '.join(missing)})")
    try:
        cfg = TrainConfig.from_dict(json.loads(cfg_path.read_text()))
    except (ValueError, TypeError, KeyError, UsageError) as e:
        raise UsageError(f"'{cfg_path}' is not the config of a `priorzoo train` run ({e})") from None
    torch_file_format(ckpt_path)
    return cfg, ckpt_path


def cpu_agent(cfg: TrainConfig) -> Agent:
    """A fresh agent of a run's config, on the CPU (to load a checkpoint into)."""
    return make_agent(get_method(cfg.method).agent, dataclasses.replace(cfg.agent, device="cpu"), obs_shape(cfg),
                      ACTION_DIM)  # fmt: skip


def load_agent(run_dir: Path) -> tuple[TrainConfig, Agent]:
    """(config, agent) of a `priorzoo train` run directory, the agent loaded strictly and safely
    on the CPU."""
    cfg, ckpt_path = read_run(run_dir)
    agent = cpu_agent(cfg)
    try:
        agent.load_state_dict(torch.load(ckpt_path, weights_only=True, map_location="cpu")["agent"])
    except (RuntimeError, ValueError, KeyError) as e:
        raise UsageError(f"checkpoint '{ckpt_path}' does not match its config: {str(e).splitlines()[0]}") from None
    return cfg, agent


# ---- the oracle value prior -------------------------------------------------------------------
def peek_run(source: Path) -> str:
    if (Path(source) / ORACLE_META).is_file():
        meta = json.loads((Path(source) / ORACLE_META).read_text())
        return f"exported oracle of {meta['task']} (from {meta['source']}); values {meta['low']:.4g} to {meta['high']:.4g}"
    cfg, ckpt_path = read_run(source)
    return (f"run directory of `priorzoo train`: {cfg.task}, --obs {cfg.obs}, --method {cfg.method}; "
            f"{ckpt_path.name} {ckpt_path.stat().st_size / 1e6:.1f} MB")  # fmt: skip


def min_q(agent: Agent, states: np.ndarray) -> np.ndarray:
    return agent.value(torch.as_tensor(states, dtype=torch.float32)).numpy()


def calibration(agent: Agent, run_dir: Path) -> tuple[float, float]:
    """The 1st and 99th percentiles of the agent's values over its last replay episodes."""
    files = sorted((Path(run_dir) / REPLAY).glob("*[0-9].npz"))[-CALIBRATION_EPISODES:]
    if not files:
        raise UsageError(f"oracle value needs the replay episodes of '{run_dir}' (replay/ is empty or gone: a "
                         "bench run with --drop-replay deletes it once the run has finished)")  # fmt: skip
    q = min_q(agent, np.concatenate([np.load(f)["state"] for f in files]))
    low, high = np.percentile(q, [1, 99])
    return float(low), float(max(high, low + 1e-6))


def load_oracle(source: Path) -> tuple[TrainConfig, Agent, float, float]:
    """(config, agent, low, high) of a state run directory (calibrated on its replay) or of an
    exported oracle (its stored calibration)."""
    source = Path(source)
    if (source / ORACLE_META).is_file():
        cfg, agent, (low, high) = load_exported(source)
    else:
        cfg, agent = load_agent(source)
        low = high = None
    if cfg.obs != "state":
        raise UsageError(f"an oracle value needs a run trained with --obs state; '{source}' used {cfg.obs}")
    if low is None:
        low, high = calibration(agent, source)
    return cfg, agent, low, high


def rescaled(q: np.ndarray, low: float, high: float, scale: float) -> np.ndarray:
    """Raw min-Q values mapped to [0, scale]: `low` to 0, `high` to scale, clipped."""
    return scale * np.clip((q - low) / (high - low), 0.0, 1.0)


def export_oracle(source: Path, out: Path, span: float | None = None) -> Path:
    """Write the compact oracle of a state run directory, or of an exported oracle, into `out`
    (see the module docstring); with `span`, calibrated to rise by it along expert episodes."""
    cfg, agent, low, high = load_oracle(source)
    meta = {"task": cfg.task, "low": low, "high": high, "calibration_episodes": CALIBRATION_EPISODES,
            "source": str(source)}  # fmt: skip
    if span is not None:
        meta.update(span_calibration(agent, cfg.task, low, high, span))
    state = agent.state_dict()
    out = writable_dir(out, "oracle folder")
    weights = {f"{part}.{k}": v.contiguous() for part in ORACLE_PARTS for k, v in state[part].items()}
    save_tensors(out / ORACLE_WEIGHTS, weights)
    atomic_write(out / CONFIG, cfg.dumps())
    return atomic_write(out / ORACLE_META, json.dumps(meta, indent=2))


def span_calibration(agent: Agent, task: str, low: float, high: float, span: float) -> dict:
    """The upper calibration point with which the oracle's mean rise from start to goal along
    the value meter's expert episodes is `span` (the lower point kept), found by bisection: the
    rise only falls as that point moves up past the calibrated one."""
    from priorzoo.priors.quality import expert_states

    q = np.array([min_q(agent, s[[0, -1]]) for s in expert_states(task)])  # (episodes, 2): start, goal

    def rise(top: float) -> float:
        v = rescaled(q, low, top, ORACLE_SCALE)
        return float(np.mean(v[:, 1] - v[:, 0]))

    own = rise(high)
    if not 0 < span <= own:
        raise UsageError(f"--span {span:g}: accepted: above 0 and at most {own:.3g}, the rise of this oracle "
                         f"as calibrated on {task} (a larger one would clip its values)")  # fmt: skip
    lo, hi = high, high + (high - low)
    while rise(hi) > span:
        lo, hi = hi, hi + 2 * (hi - low)
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if rise(mid) > span else (lo, mid)
    return {"high": hi, "span": span, "calibrated_span": own, "span_episodes": len(q)}


def read_oracle_task(source: Path) -> str:
    """The task of a state run directory or an exported oracle."""
    source = Path(source)
    if (source / ORACLE_META).is_file():
        return json.loads((source / ORACLE_META).read_text())["task"]
    return read_run(source)[0].task


def load_exported(source: Path) -> tuple[TrainConfig, Agent, tuple[float, float]]:
    """(config, agent with its actor and critic loaded strictly, (low, high)) of an exported oracle."""
    from safetensors.torch import load_file

    meta = json.loads((source / ORACLE_META).read_text())
    cfg = TrainConfig.from_dict(json.loads((source / CONFIG).read_text()))
    agent, weights = cpu_agent(cfg), load_file(str(source / ORACLE_WEIGHTS))
    held = {k.split(".", 1)[0] for k in weights}
    if held != set(ORACLE_PARTS):
        raise UsageError(f"'{source / ORACLE_WEIGHTS}' holds {sorted(held)}, expected {list(ORACLE_PARTS)}")
    try:
        for part in ORACLE_PARTS:
            state = {k.split(".", 1)[1]: v for k, v in weights.items() if k.startswith(f"{part}.")}
            group.load_member_state(getattr(agent, part), 0, state)
    except RuntimeError as e:
        raise UsageError(f"'{source / ORACLE_WEIGHTS}' does not match its config: {str(e).splitlines()[0]}") from None
    return cfg, agent, (float(meta["low"]), float(meta["high"]))


@register_prior(
    "value",
    "oracle",
    "min_k Q_k(s, pi(s)) of a trained state agent (a run dir or an exported oracle), rescaled to [0, SCALE]",
    params=(Param("scale", 0, 1000, ORACLE_SCALE),),
    checkpoint=True,
    needs={"state"},
    header=peek_run,
)
class OracleValue(ValuePrior):
    def __init__(self, task: Task, seed: int, scale: float, source: Path) -> None:
        super().__init__(task, seed)
        cfg, self.agent, self.low, self.high = load_oracle(source)
        if cfg.task != task.name:
            raise UsageError(f"oracle value from '{source}' was trained on {cfg.task}, not {task.name}")
        self.scale = scale

    def raw(self, states: np.ndarray) -> np.ndarray:
        return min_q(self.agent, np.asarray(states, np.float32))

    def __call__(self, obs: Obs) -> np.ndarray:
        return rescaled(self.raw(obs["state"]), self.low, self.high, self.scale).astype(np.float32)
