"""Value priors that need no training of their own: the paper's oracle value, a distance potential.

`value=oracle-SCALE@RUN_DIR` reads a trained agent (a run directory of `priorzoo train` with
`--obs state`) and returns `min_k Q_k(s, pi(s))` rescaled to [0, SCALE]: 0 at the 1st and SCALE
at the 99th percentile of the agent's own values over its last replay episodes, clipped. The
raw Q of a FAC agent (alpha = 100) reaches thousands; the rescaling keeps the shaping term on a
fixed, documented scale whatever reward the oracle agent was trained with.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from priorzoo.errors import UsageError
from priorzoo.priors.base import Obs, ValuePrior
from priorzoo.priors.registry import Param, register_prior
from priorzoo.tasks import Task

CALIBRATION_EPISODES = 100


def read_run(run_dir: Path):
    """(its TrainConfig, its checkpoint file) of a `priorzoo train` run directory, checked."""
    from priorzoo.config import TrainConfig
    from priorzoo.priors.vip import torch_file_format
    from priorzoo.train import CHECKPOINT

    cfg_path, ckpt_path = Path(run_dir) / "config.json", Path(run_dir) / CHECKPOINT
    if not cfg_path.is_file() or not ckpt_path.is_file():
        raise UsageError(f"'{run_dir}' is not a run directory of `priorzoo train` (no config.json/{CHECKPOINT})")
    try:
        cfg = TrainConfig.from_dict(json.loads(cfg_path.read_text()))
    except (ValueError, TypeError, KeyError) as e:
        raise UsageError(f"'{cfg_path}' is not the config of a `priorzoo train` run ({e})") from None
    torch_file_format(ckpt_path)
    return cfg, ckpt_path


def peek_run(run_dir: Path) -> str:
    cfg, ckpt_path = read_run(run_dir)
    return (f"run directory of `priorzoo train`: {cfg.task}, --obs {cfg.obs}, --method {cfg.method}; "
            f"{ckpt_path.name} {ckpt_path.stat().st_size / 1e6:.1f} MB")  # fmt: skip


def load_agent(run_dir: Path):
    """The agent of a `priorzoo train` run directory, loaded strictly and safely."""
    from priorzoo.agent.drqv2 import DrQV2Agent

    cfg, ckpt_path = read_run(run_dir)
    agent = DrQV2Agent(cfg.agent.__class__(**{**cfg.agent.__dict__, "device": "cpu"}), (39,))
    try:
        agent.load_state_dict(torch.load(ckpt_path, weights_only=True, map_location="cpu")["agent"])
    except (RuntimeError, ValueError, KeyError) as e:
        raise UsageError(f"checkpoint '{ckpt_path}' does not match its config: {str(e).splitlines()[0]}") from None
    return cfg, agent


@register_prior(
    "value",
    "oracle",
    "min_k Q_k(s, pi(s)) of a trained state agent (a run dir), rescaled to [0, SCALE]",
    params=(Param("scale", 0, 1000, 10),),
    checkpoint=True,
    needs={"state"},
    header=peek_run,
)
class OracleValue(ValuePrior):
    def __init__(self, task: Task, seed: int, scale: float, source: Path) -> None:
        super().__init__(task, seed)
        cfg, self.agent = load_agent(source)
        if cfg.obs != "state":
            raise UsageError(f"oracle value needs a run trained with --obs state; '{source}' used {cfg.obs}")
        if cfg.task != task.name:
            raise UsageError(f"oracle value from '{source}' was trained on {cfg.task}, not {task.name}")
        self.scale = scale
        self.low, self.high = self.calibrate(source)

    def raw(self, states: np.ndarray) -> np.ndarray:
        return self.agent.value(torch.as_tensor(states, dtype=torch.float32)).numpy()

    def calibrate(self, run_dir: Path) -> tuple[float, float]:
        files = sorted((run_dir / "replay").glob("*[0-9].npz"))[-CALIBRATION_EPISODES:]
        if not files:
            raise UsageError(f"oracle value needs the replay episodes of '{run_dir}' (replay/ is empty)")
        states = np.concatenate([np.load(f)["state"] for f in files])
        q = self.raw(states)
        low, high = np.percentile(q, [1, 99])
        return float(low), float(max(high, low + 1e-6))

    def __call__(self, obs: Obs) -> np.ndarray:
        q = self.raw(np.asarray(obs["state"], np.float32))
        return (self.scale * np.clip((q - self.low) / (self.high - self.low), 0.0, 1.0)).astype(np.float32)


@register_prior(
    "value",
    "goal-distance",
    "-SCALE * ||object - goal|| from the state: a privileged hand-made potential, "
    "a stand-in value prior for CPU runs (not a foundation prior)",
    params=(Param("scale", 0, 1000, 10),),
    needs={"state"},
)
class GoalDistanceValue(ValuePrior):
    # Meta-World's state: [4:7] is the first object's position, [36:39] the goal position.
    def __init__(self, task: Task, seed: int, scale: float) -> None:
        super().__init__(task, seed)
        self.scale = scale

    def __call__(self, obs: Obs) -> np.ndarray:
        s = np.asarray(obs["state"], np.float32)
        return (-self.scale * np.linalg.norm(s[:, 4:7] - s[:, 36:39], axis=1)).astype(np.float32)
