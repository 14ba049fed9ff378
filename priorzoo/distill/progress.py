"""A progress value: the goal-embedding distance trained to measure how much of the task is left.

Same network and prior structure as the in-domain VIP (priorzoo.distill.indomain_vip), another
objective. On task videos that reach their goal (cut at their first success), with frame t of a
video of T + 1 frames and g its goal frame,

    L = E[(||phi(o_t) - phi(g)||_2 / scale - (1 - t / T))^2],

so V(o) = -||phi(o) - phi(g)|| runs from about -scale at a video's start to 0 at its goal: a
regression of progress, read from the same pixels VIP reads (no state, action or reward). Why not
VIP's objective: on this domain's small data it ranks frames by progress barely better than an
untrained encoder (Spearman 0.70 vs 0.62 held out; the VIP card), and training it harder ranked
worse (reports/learned_priors/vip_lr/), while the value the prior is judged on (the meters'
value_spearman) is the ordering along an episode. `scale` is the value's span along a video.

A sample is one frame; its video's goal frame is embedded once per batch however many of the
batch's frames share it (each frame and each goal shifted on its own). `val_spearman` as VIP's:
on held-out videos, Spearman between V(o_t) and t. `value=progress@PATH` uses the checkpoint
through GoalImageValue (the goal: the scripted expert's first success frame on the layout).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np
import torch

from priorzoo.distill.indomain_vip import fit_goal_embedding
from priorzoo.distill.pipeline import Card, ship_trained
from priorzoo.distill.settings import ProgressSettings
from priorzoo.distill.training import random_shift
from priorzoo.nets import GoalEmbedding
from priorzoo.priors.quality import VALUE_COLUMNS

# the card's quality: the VIP card's four columns and the noisy / failed-episode Spearman
CARD_COLUMNS = (*VALUE_COLUMNS[:4], "value_noisy_spearman", "value_failed_spearman")


class ProgressBatches:
    """(frames, goal index, remaining progress) per batch: the batch's frames, then the distinct
    goal frames of their videos; frame i's goal is frames[B + goal_index[i]]."""

    def __init__(self, videos: list[np.ndarray], shift: int) -> None:
        self.frames = np.concatenate(videos)
        lengths = np.array([len(v) for v in videos])
        video_of = np.repeat(np.arange(len(videos)), lengths)
        self.goal_of = (np.cumsum(lengths) - 1)[video_of]  # each video's last frame
        t = np.concatenate([np.arange(n) for n in lengths])
        self.remaining = (1.0 - t / (lengths[video_of] - 1)).astype(np.float32)
        self.size, self.shift = len(self.frames), shift

    def batch(self, indices: np.ndarray, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        goals, goal_index = np.unique(self.goal_of[indices], return_inverse=True)
        frames = random_shift(self.frames[np.concatenate([indices, goals])], self.shift, rng)
        return (torch.from_numpy(frames), torch.from_numpy(goal_index.astype(np.int64)),
                torch.from_numpy(self.remaining[indices]))  # fmt: skip


def progress_loss(model: GoalEmbedding, frames: torch.Tensor, goal_index: torch.Tensor, remaining: torch.Tensor,
                  scale: float) -> torch.Tensor:  # fmt: skip
    e = model(frames).float()
    n = len(goal_index)
    distance = torch.linalg.vector_norm(e[:n] - e[n:][goal_index], dim=-1)
    return ((distance / scale - remaining) ** 2).mean()


def run_progress(settings: ProgressSettings, stop_after: int | None = None, progress: bool = True) -> Path | None:
    fitted = fit_goal_embedding(settings, ProgressBatches, partial(progress_loss, scale=settings.scale), "progress",
                                {"scale": settings.scale}, stop_after, progress)  # fmt: skip
    if fitted is None:
        return None
    return ship_trained("progress", settings, fitted.model, fitted.result, Card(
        "value", "progress", fitted.arch, fitted.tasks, fitted.data_command, fitted.metrics,
        about="Progress value prior: V(o) = -||phi(o) - phi(g)||_2, g = the scripted expert's first success frame "
              "on the episode's layout, phi trained so that ||phi(o_t) - phi(g)|| / "
              f"{settings.scale:g} regresses the fraction of the video left, 1 - t/T (reads pixels only: no "
              f"state, action or reward); phi = the paper's downsample model ({settings.size} size: "
              f"{settings.channels} planes) + Linear -> {settings.embed_dim}, trained on {fitted.summary}. ",
        quality=f"Quality: evaluate_prior along {settings.eval_episodes} scripted-expert episodes per task, and as "
                "many noisy-expert ones (value_noisy_spearman: Spearman with the env's dense reward, a privileged "
                "yardstick; value_failed_spearman: the same on those that fail). Metrics: mean_* = evaluate_prior "
                "averaged over the tasks; val_spearman / train_spearman = value against progress on the held-out / "
                "training videos (priorzoo/distill/progress.py).",
        batch=" frames (+ their goals)", columns=CARD_COLUMNS), progress)  # fmt: skip
