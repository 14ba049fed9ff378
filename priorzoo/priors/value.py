"""Value priors that need no training of their own: the paper's oracle value, a distance potential.

`value=oracle-SCALE@RUN_DIR` reads a trained agent (a run directory of `priorzoo train` with
`--obs state`) and returns `min_k Q_k(s, pi(s))` rescaled to [0, SCALE]: 0 at the 1st and SCALE
at the 99th percentile of the agent's own values over its last replay episodes, clipped. The
raw Q of a FAC agent (alpha = 100) reaches thousands; the rescaling keeps the shaping term on a
fixed, documented scale whatever reward the oracle agent was trained with.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from priorzoo.errors import UsageError
from priorzoo.priors.base import Obs, ValuePrior
from priorzoo.priors.registry import Param, register_prior
from priorzoo.rundir import REPLAY, load_agent, read_run
from priorzoo.tasks import Task

CALIBRATION_EPISODES = 100


def peek_run(run_dir: Path) -> str:
    cfg, ckpt_path = read_run(run_dir)
    return (f"run directory of `priorzoo train`: {cfg.task}, --obs {cfg.obs}, --method {cfg.method}; "
            f"{ckpt_path.name} {ckpt_path.stat().st_size / 1e6:.1f} MB")  # fmt: skip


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
        files = sorted((run_dir / REPLAY).glob("*[0-9].npz"))[-CALIBRATION_EPISODES:]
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
