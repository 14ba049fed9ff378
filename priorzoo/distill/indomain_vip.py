"""In-domain VIP: the VIP objective (Ma et al., 2022) on this domain's task videos, a small encoder.

The objective, as facebookresearch/vip's trainer computes it: sample a video, then indices
start < goal and t in [start, goal), t' = t + 1 (its data loader's sampling); with
V(o) = -||phi(o) - phi(o_goal)||_2 and the reward r = -1 of every step before the goal,

    L = (1 - gamma) * E[-V(o_start)] + log E[exp(-(r + gamma * V(o_t') - V(o_t)))],

gamma = 0.98, no extra negatives, no L1/L2 penalty (its in-domain config). The log-mean-exp is
computed as logsumexp - log(n) (the same value, without overflow). Videos are the noisy-expert
episodes of a data directory cut at their first success (the frame the value prior's goal image
shows, priorzoo.priors.vip) and those that never succeed are left out, or a video folder whose
videos end at their goal. The encoder is the downsample model plus a linear projection: a
task-agnostic phi (the goal image names the task). `value=vip-indomain@PATH` uses it through
`GoalImageValue`, goal = the scripted expert's first success frame of the episode's layout.

An epoch is as many samples as there are video frames, batch 64 samples (256 frames through the
encoder; the reference uses 32 at 224 px). `val_spearman`: on held-out videos, Spearman rank
correlation between V(o_t) (goal = the video's last frame) and t; `val_spearman_untrained`, the
same for the encoder as initialised (raw pixel structure already ranks frames somewhat).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr

from priorzoo.distill.data import MANIFEST, read_manifest, split_episodes
from priorzoo.distill.pipeline import Card, seeded, ship_trained, train_network
from priorzoo.distill.settings import ProgressSettings, VIPSettings
from priorzoo.distill.training import Batches, FitResult, predict, random_shift
from priorzoo.distill.videos import Video, load_videos, video_tasks
from priorzoo.errors import UsageError
from priorzoo.nets import GoalEmbedding
from priorzoo.priors.quality import VALUE_COLUMNS


class VIPBatches:
    """(o_start, o_goal, o_t, o_t+1) per sample, drawn as VIP's loader draws them; each frame
    shifted on its own. A sample index picks a video (so videos are drawn by their length)."""

    def __init__(self, videos: list[np.ndarray], shift: int) -> None:
        self.frames = np.concatenate(videos)
        lengths = np.array([len(v) for v in videos])
        self.starts, self.lengths = np.cumsum(lengths) - lengths, lengths
        self.video_of = np.repeat(np.arange(len(videos)), lengths)
        self.size, self.shift = len(self.frames), shift

    def batch(self, indices: np.ndarray, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        v = self.video_of[indices]
        length = self.lengths[v]
        start = rng.integers(0, length - 2)
        goal = rng.integers(start + 1, length)
        t = rng.integers(start, goal)
        picks = np.stack([start, goal, t, np.minimum(t + 1, goal)], 1) + self.starts[v][:, None]
        frames = random_shift(self.frames[picks.reshape(-1)], self.shift, rng)
        return (torch.from_numpy(frames),)  # (4B, 3, 84, 84): start, goal, t, t+1 of each sample


def vip_loss(model: GoalEmbedding, frames: torch.Tensor, gamma: float) -> torch.Tensor:
    e = model(frames).float().view(-1, 4, model.project.out_features)
    e0, eg, es0, es1 = e.unbind(1)
    v0 = -torch.linalg.vector_norm(e0 - eg, dim=-1)
    vs = -torch.linalg.vector_norm(es0 - eg, dim=-1)
    vs1 = -torch.linalg.vector_norm(es1 - eg, dim=-1)
    reward = -1.0  # VIP's (s_t == goal) - 1: t < goal always
    x = -(reward + gamma * vs1 - vs)
    return (1 - gamma) * (-v0).mean() + torch.logsumexp(x, 0) - math.log(len(x))


def goal_videos(videos: list[Video]) -> list[Video]:
    """Rendered videos cut at their first success (unsuccessful ones dropped); others as they are."""
    out = []
    for v in videos:
        end = len(v.frames) - 1
        if v.success is not None:
            hits = np.flatnonzero(v.success > 0.5)
            if not len(hits):
                continue
            end = int(hits[0])
        if end >= 2:  # VIP's sampling needs 3 frames
            out.append(Video(v.task, v.name, v.frames[: end + 1]))
    return out


def progress_spearman(model: GoalEmbedding, videos: list[Video]) -> float:
    rhos = []
    for v in videos:
        e = predict(model, v.frames)
        value = -np.linalg.norm(e - e[-1], axis=1)
        rhos.append(0.0 if np.ptp(value) == 0 else float(spearmanr(value, np.arange(len(value))).statistic))
    return float(np.mean(rhos)) if rhos else float("nan")


@dataclass
class GoalEmbeddingFit:
    """A goal-embedding encoder trained on goal videos (VIP's objective or another), for its card."""

    model: GoalEmbedding
    result: FitResult
    arch: dict
    tasks: list[str]
    metrics: dict
    data_command: str  # the command that rendered the videos ('' for videos made elsewhere)
    summary: str  # what it was trained on: "<source>: N videos (F frames) train, M held out (...)"


def fit_goal_embedding(settings: VIPSettings | ProgressSettings, batches: Callable[[list[np.ndarray], int], Batches],
                       loss: Callable[..., torch.Tensor], label: str, fingerprint: dict,
                       stop_after: int | None = None, progress: bool = True) -> GoalEmbeddingFit | None:  # fmt: skip
    """GoalEmbedding trained with `loss` on `batches` of the settings' goal videos (held-out ones
    apart); None when `stop_after` ended it first. `fingerprint`: the objective's own settings."""
    settings.check_paths()
    all_videos = load_videos(settings.videos)
    videos = goal_videos(all_videos)
    if not videos:
        raise UsageError(f"no video in '{settings.videos}' reaches its goal (with at least 3 frames)")
    train, val = split_episodes(videos, settings.val_fraction)
    arch = {"network": "vip", "channels": settings.channels, "size": settings.size,
            "embed_dim": settings.embed_dim, "image_size": 84}  # fmt: skip
    data = batches([v.frames for v in train], settings.shift)
    fingerprint = {"arch": arch, "videos": [f"{v.task}/{v.name}:{len(v.frames)}" for v in train],
                   "shift": settings.shift, **fingerprint}  # fmt: skip
    encoder = partial(GoalEmbedding, settings.channels, settings.embed_dim)
    # pixel distances already rank frames by progress somewhat: the untrained encoder (the same
    # initial weights as the one trained) is the baseline
    untrained = progress_spearman(seeded(settings.seed, encoder).eval(), val)
    model, result = train_network(settings, encoder, data, loss, label=label, fingerprint=fingerprint,
                                  stop_after=stop_after, progress=progress)  # fmt: skip
    if not result.finished:
        return None
    metrics = {"val_spearman": progress_spearman(model, val), "val_spearman_untrained": untrained,
               "train_spearman": progress_spearman(model, train),
               "train_loss": result.epoch_losses[-1], "train_frames": data.size}  # fmt: skip
    rendered = (Path(settings.videos) / MANIFEST).is_file()
    source = (f"the noisy-expert episodes of {settings.videos} cut at their first success "
              f"({len(videos)} of {len(all_videos)} succeed)") if rendered else f"the videos in {settings.videos}"
    summary = (f"{source}: {len(train)} videos ({data.size} frames) train, {len(val)} held out (progress Spearman "
               f"{metrics['val_spearman']:.2f} there, {untrained:.2f} for the untrained encoder)")  # fmt: skip
    data_command = read_manifest(settings.videos)["command"] if rendered else ""
    return GoalEmbeddingFit(model, result, arch, video_tasks(videos), metrics, data_command, summary)


def run_vip(settings: VIPSettings, stop_after: int | None = None, progress: bool = True) -> Path | None:
    fitted = fit_goal_embedding(settings, VIPBatches, lambda m, f: vip_loss(m, f, settings.gamma), "vip",
                                {"gamma": settings.gamma}, stop_after, progress)  # fmt: skip
    if fitted is None:
        return None
    return ship_trained("vip", settings, fitted.model, fitted.result, Card(
        "value", "vip-indomain", fitted.arch, fitted.tasks, fitted.data_command, fitted.metrics,
        about="In-domain VIP value prior: V(o) = -||phi(o) - phi(g)||_2, g = the scripted expert's first "
              "success frame on the episode's layout; phi = the paper's downsample model "
              f"({settings.size} size: {settings.channels} planes) + Linear -> {settings.embed_dim}, trained with "
              f"the VIP objective (gamma {settings.gamma:g}) on {fitted.summary}. ",
        quality=f"Quality: evaluate_prior along {settings.eval_episodes} scripted-expert episodes per task. Metrics: "
                "mean_* = evaluate_prior averaged over the tasks; val_spearman / train_spearman = value against "
                "progress on the held-out / training videos (priorzoo/distill/indomain_vip.py).",
        batch=" samples x 4 frames", columns=VALUE_COLUMNS[:4]), progress)  # fmt: skip
