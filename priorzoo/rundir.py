"""A training run's directory: its file names, its episode seeds and the counters its checkpoint holds.

    RUN/config.json  eval.csv  train.csv  checkpoint.pt  replay/<episode>.npz

Below the priors, the loggers and the trainer, which all name these files or seeds; rebuilding a
trained agent from a run directory needs the run config, so it sits above them (priorzoo.trained).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from priorzoo.envs import STATE_DIM

CONFIG = "config.json"
CHECKPOINT = "checkpoint.pt"
EVAL_CSV = "eval.csv"
TRAIN_CSV = "train.csv"
REPLAY = "replay"


def episode_seed(run_seed: int, split: int, index: int) -> int:
    """Independent, reproducible seed per (run, split, episode); split 0 = train, 1 = eval."""
    return int(np.random.SeedSequence([run_seed, split, index]).generate_state(1)[0])


def obs_shape(cfg) -> tuple[int, ...]:
    """What the agent of a TrainConfig sees: the state vector, or `frame_stack` stacked RGB frames."""
    return (3 * cfg.frame_stack, cfg.image_size, cfg.image_size) if cfg.obs == "pixels" else (STATE_DIM,)


@dataclass
class Counters:
    """How far a run is: saved in its checkpoint ("counters"), restored on resume."""

    step: int = 0  # agent steps
    frame: int = 0  # environment steps
    episode: int = 0  # training episodes finished
    evals: int = 0  # evaluations done
    wall_time: float = 0.0  # seconds of training, summed over resumes
    eval_rows: list[dict] = field(default_factory=list)
    train_rows: list[dict] = field(default_factory=list)
    logged: dict[str, list[int]] = field(default_factory=dict)  # logger -> [eval rows, train rows] sent to it

    @property
    def point(self) -> tuple[int, int, int, int]:
        """Where training stands; runs train side by side only from the same point (a checkpoint at
        frame 0 after the first evaluation is not where a run without one starts)."""
        return self.step, self.frame, self.episode, self.evals


def checkpoint_counters(run_dir: Path) -> Counters:
    """How far a run directory's checkpoint is: where it resumes (Counters(): none yet)."""
    path = Path(run_dir) / CHECKPOINT
    if not path.is_file():
        return Counters()
    return Counters(**torch.load(path, weights_only=True, map_location="cpu", mmap=True)["counters"])
