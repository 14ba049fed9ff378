"""Evaluate a trained run again from its checkpoint: `priorzoo eval RUN_DIR`, `priorzoo.evaluate`.

The agent is rebuilt from the run's config and checkpoint as the oracle value prior reads one
(`trained.load_agent`: the agent of any registered method, loaded strictly), and acts with its
deterministic actor through the trainer's own evaluation loop (`Trainer.eval_episodes`) on the
run's evaluation seeds: episode i is seeded by (run seed, split 1, i), the episodes every
evaluation of the run used, so with the run's `eval_episodes` the success rate equals its last
evaluation's in eval.csv. No prior is built: the evaluations of training never act on one.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from priorzoo.checks import writable_dir, writable_file
from priorzoo.files import atomic_write
from priorzoo.rundir import checkpoint_counters
from priorzoo.trained import load_agent, read_run
from priorzoo.trainer import Trainer

RESULT = "evaluation.json"  # written into the run directory unless told otherwise


def evaluate(run_dir: Path, episodes: int = 20, video: Path | None = None, out: Path | None = None) -> dict:
    """Evaluate the checkpoint of `run_dir` on its first `episodes` evaluation seeds; film each
    episode into `video`/episode_<i>.mp4. Writes the result (also returned) as JSON to `out`
    (default RUN_DIR/evaluation.json). A directory without a checkpoint is a UsageError."""
    run_dir = Path(run_dir)
    read_run(run_dir)  # a committed run (results, no checkpoint.pt) is one line, before anything is written
    out = writable_file(out if out is not None else run_dir / RESULT, "evaluation file")
    if video is not None:
        writable_dir(video, "video directory")
    cfg, agent = load_agent(run_dir)
    trainer = Trainer([cfg], [run_dir], progress=False, agent=agent)
    try:
        films = [] if video is None else [Path(video) / f"episode_{i}.mp4" for i in range(episodes)]
        [(successes, returns)] = trainer.eval_episodes(episodes, lambda i, m: films[i] if films else None)
    finally:
        trainer.close()
    result = {"run": str(run_dir), "task": cfg.task, "method": cfg.method, "obs": cfg.obs,
              "checkpoint_frame": checkpoint_counters(run_dir).frame, "episodes": episodes,
              "success_rate": float(np.mean(successes)), "return": float(np.mean(returns)),
              "successes": successes, "videos": [str(p) for p in films]}  # fmt: skip
    atomic_write(out, json.dumps(result, indent=2) + "\n")
    return result
