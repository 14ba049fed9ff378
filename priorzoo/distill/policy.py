"""The distilled policy prior M_pi(o | T): task videos -> IDM pseudo-actions -> supervised policy.

Section 4.3 / appendix A.3: videos of each task (the paper: 100 Seer videos per task, 1000 for
bin-picking) are labelled frame by frame with the inverse dynamics model, a_t = rho(o_t, o_{t+1})
(or the wider frame window the IDM was trained on), and one multi-task policy learns
o_t, one-hot(T) -> a_t by regression (MSE, tanh output). Videos are a folder from any generator
(priorzoo.distill.videos) or the noisy-expert episodes of a data directory; for the latter the
true actions are known, so the pseudo-labels' own error is reported (`label_mse`), and the
policy's error against the true actions (`val_true_mse`) beside its error against the labels it
learned (`val_label_mse`). `--opening PATH` takes the gripper's labels from the fingers' opening
that an opening reader reads instead (priorzoo.distill.opening; the IDM's x, y, z stay). Two
diagnostic switches: `--labels true` trains on those true actions instead (the pipeline's upper
bound: what the learner reaches with perfect labels), and `--successful-only` keeps the videos
that reach success.
"""

from __future__ import annotations

import hashlib
import sys
from functools import partial
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from priorzoo.config import check_device
from priorzoo.distill.data import MANIFEST, read_manifest, split_episodes
from priorzoo.distill.idm import action_errors, label_actions, load_idm
from priorzoo.distill.opening import check_locator, label_with_opening, load_opening
from priorzoo.distill.pipeline import Card, chain, ship_trained, train_network
from priorzoo.distill.settings import PolicySettings
from priorzoo.distill.training import FrameBatches, predict
from priorzoo.distill.videos import Video, load_videos, video_tasks
from priorzoo.errors import UsageError
from priorzoo.nets import TaskConditioned
from priorzoo.priors.quality import POLICY_COLUMNS


def policy_loss(model: TaskConditioned, frames: torch.Tensor, task_ids: torch.Tensor,
                actions: torch.Tensor) -> torch.Tensor:  # fmt: skip
    return F.mse_loss(torch.tanh(model(frames, task_ids).float()), actions)


def policy_actions(model: TaskConditioned, frames: np.ndarray, task_id: int) -> np.ndarray:
    return predict(model, frames, np.full(len(frames), task_id), fn=lambda f, t: torch.tanh(model(f, t)))


def samples(videos: list[Video], labels: list[np.ndarray], tasks: list[str], shift: int) -> FrameBatches:
    """Every frame but each video's last (which has no next frame, so no label)."""
    return FrameBatches(np.concatenate([v.frames[:-1] for v in videos]),
                        np.concatenate([np.full(len(v.frames) - 1, tasks.index(v.task)) for v in videos]),
                        np.concatenate(labels), shift)  # fmt: skip


def run_policy(settings: PolicySettings, stop_after: int | None = None, progress: bool = True) -> Path | None:
    settings.check_paths()
    if settings.labels == "true" and settings.opening is not None:
        raise UsageError(f"--opening {settings.opening} relabels the IDM's pseudo-actions; with --labels true "
                         "there are none (accepted: --labels idm with --opening, or no --opening)")  # fmt: skip
    videos = load_videos(settings.videos)
    tasks = video_tasks(videos)
    if settings.successful_only:  # a demonstration that fails teaches its failure
        kept = [v for v in videos if v.success is None or v.success.max() > 0.5]
        if not kept:
            raise UsageError(f"--successful-only: none of the {len(videos)} videos in {settings.videos} reaches "
                             "success; accepted: videos of which some succeed")  # fmt: skip
        videos = kept
    if settings.labels == "true":
        labels, labeller, commands = _recorded_actions(videos, settings.videos), "their recorded actions", []
    else:
        idm, idm_config = load_idm(settings.idm)
        device = check_device(settings.device)
        idm.to(device)  # labelling runs where training does
        reader, reader_config = load_opening(settings.opening) if settings.opening is not None else (None, {})
        if reader is not None:  # refused before the labelling, not after it
            check_locator(idm, settings.idm, reader_config["arch"]["pads"])
            reader.to(device)
        if progress:
            print(f"[policy] labelling {len(videos)} videos ({sum(len(v.frames) for v in videos)} frames) "
                  f"with the IDM {settings.idm}", file=sys.stderr, flush=True)  # fmt: skip
        labeller = f"pseudo-actions by the inverse dynamics model {settings.idm}"
        commands = [idm_config["train_command"]]
        if reader is None:
            labels = [label_actions(idm, v.frames) for v in videos]
        else:  # the gripper from how open the fingers are, not from their motion
            labels = [label_with_opening(idm, reader, reader_config, v.frames) for v in videos]
            labeller += f", the gripper's from the fingers' opening read by {settings.opening}"
            commands.append(reader_config["train_command"])
    known = [i for i, v in enumerate(videos) if v.actions is not None]
    metrics = {}
    if known and settings.labels == "idm":
        metrics.update(action_errors(np.concatenate([labels[i] for i in known]),
                                     np.concatenate([videos[i].actions for i in known]), "label_"))  # fmt: skip
    index = {id(v): i for i, v in enumerate(videos)}
    train, val = split_episodes(videos, settings.val_fraction)
    arch = {"network": "policy", "channels": settings.channels, "size": settings.size, "n_tasks": len(tasks),
            "image_size": 84, "output": "tanh",
            **({"readout": settings.readout} if settings.readout != "pool" else {})}  # fmt: skip
    data = samples(train, [labels[index[id(v)]] for v in train], tasks, settings.shift)
    fingerprint = {"arch": arch, "tasks": tasks, "shift": settings.shift,
                   "labels": hashlib.sha1(data.targets.tobytes()).hexdigest()}  # fmt: skip
    build = partial(TaskConditioned, settings.channels, len(tasks), 4, settings.readout)
    model, result = train_network(settings, build, data, policy_loss, label="policy", fingerprint=fingerprint,
                                  stop_after=stop_after, progress=progress)  # fmt: skip
    if not result.finished:
        return None
    if val:
        pred = [policy_actions(model, v.frames[:-1], tasks.index(v.task)) for v in val]
        val_labels = np.concatenate([labels[index[id(v)]] for v in val])
        metrics.update(action_errors(np.concatenate(pred), val_labels, "val_label_"))
        if all(v.actions is not None for v in val):
            metrics.update(action_errors(np.concatenate(pred), np.concatenate([v.actions for v in val]), "val_true_"))
    metrics["train_loss"] = result.epoch_losses[-1]
    source = (f"the noisy-expert episodes of {settings.videos} (noise std {read_manifest(settings.videos)['noise']:g})"
              if (Path(settings.videos) / MANIFEST).is_file() else f"the videos in {settings.videos}")  # fmt: skip
    if settings.successful_only:
        source += " that reach success"
    return ship_trained("policy", settings, model, result, Card(
        "policy", "distilled", arch, tasks, chain(*commands, _videos_command(settings.videos)),
        metrics,
        about="Distilled policy prior M_pi(o | T) (the paper's appendix A.3 architecture at "
              f"{settings.size} size: {settings.channels} planes, one-hot of {len(tasks)} tasks"
              + ("; with each plane's soft-argmax position in the 21x21 map beside the pooling (readout keypoints)"
                 if settings.readout == "keypoints" else "") + "): one 84x84 RGB "
              f"frame -> an action. Data: {len(videos)} videos, {source}, labelled with {labeller}"
              + (f" (label MSE {metrics['label_mse']:.4f} against the true actions)" if "label_mse" in metrics else "")
              + (" (the pipeline's upper bound, for diagnosis: no pseudo-actions, so not distilled from videos)"
                 if settings.labels == "true" else "")
              + f"; {len(train)} videos ({data.size} frames) train, {len(val)} held out. ",
        quality=f"Quality: evaluate_prior with {settings.eval_episodes} episodes per task (success alone, "
                "distance to the scripted expert's action). Metrics: mean_* = evaluate_prior averaged over the "
                "tasks; label_* = the IDM's pseudo-labels against the true actions; val_label_* / val_true_* = "
                "the policy on held-out videos against the pseudo-labels / the true actions "
                "(priorzoo/distill/policy.py).",
        training={"videos": len(videos), "train_frames": data.size}, columns=POLICY_COLUMNS[:4]), progress)  # fmt: skip


def _recorded_actions(videos: list[Video], folder: Path) -> list[np.ndarray]:
    missing = [v for v in videos if v.actions is None]
    if missing:
        raise UsageError(f"--labels true: {len(missing)} videos in {folder} have no recorded actions "
                         f"(e.g. {missing[0].task}); accepted: a data directory of `priorzoo distill data`")
    return [v.actions.astype(np.float32) for v in videos]


def _videos_command(videos: Path) -> str:
    """The data command of rendered videos; '' for a folder made elsewhere."""
    return read_manifest(videos)["command"] if (Path(videos) / MANIFEST).is_file() else ""
