"""The fingers' opening read from frames: a gripper labeller beside the inverse dynamics model.

The keypoint IDM reads the gripper's command from the fingers' motion, and a task that holds a
grasp loses it: cloned on the state with the IDM's gripper labels, hammer falls from 0.98 to
0.15; with a gripper read from how open the fingers are, it is back at 0.92
(reports/learned_priors/policy_diagnosis.md, section 8). The rule (`gripper_from_opening`):
close (+1) where the fingers are closing or closed after the transition, open (-1) elsewhere; the
fingers are speed-commanded, so a held grasp shows as closed fingers, not as motion.

`priorzoo distill opening` trains nets.OpeningReader to read the opening from a CROP x CROP patch
around the finger pads, on the rendered rollouts of `priorzoo distill data`, supervised by the
state's opening (the robot's proprioception, as the IDM's keypoints are supervised by the sim's
projection; nothing of a task's state). Training patches are centred on the pads' true positions
(replayed, `replay_arm_keypoints`) moved by up to `shift` px, so that it reads patches centred
where a keypoint IDM locates the pads, as it does when it labels. The threshold on the read
opening is the one of THRESHOLDS that best reproduces the state's rule on the training episodes;
the held-out episodes measure the reader with their patches centred where `--idm` locates the
pads (the labelling's own error).

`priorzoo distill policy --opening PATH` then takes the videos' gripper labels from it (the IDM's
x, y, z stay). The checkpoint is a `component`-kind folder named `opening`.
"""

from __future__ import annotations

import hashlib
import itertools
from collections.abc import Sequence
from functools import partial
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from priorzoo.checkpoint import COMPONENT, load_prior_checkpoint
from priorzoo.distill.data import EpisodeRecord, load_episodes, read_manifest, replay_arm_keypoints, split_episodes
from priorzoo.distill.idm import actions_from_points, load_idm
from priorzoo.distill.pipeline import Card, chain, ship_trained, train_network
from priorzoo.distill.settings import OpeningSettings
from priorzoo.distill.training import predict
from priorzoo.errors import UsageError
from priorzoo.nets import CROP, IMAGE_SIZE, KeypointIDM, OpeningReader, network_of

OPENING = 3  # the state's finger opening: 1 fully open, as every episode starts; ~0.5 on an object
CLOSED = 0.95  # below it the fingers count as closing or closed
THRESHOLDS = (0.95, 0.9, 0.85, 0.8, 0.75, 0.7)  # the read opening's, calibrated to the state's rule
PADS = ("rightpad", "leftpad")


def gripper_from_opening(opening: np.ndarray, closed: float) -> np.ndarray:
    """(T+1,) openings of a video's frames -> (T,) gripper commands: +1 where the opening after the
    transition is below `closed`, -1 elsewhere."""
    return np.where(opening[1:] < closed, 1.0, -1.0).astype(np.float32)


def rule_departures(truth: np.ndarray, read: np.ndarray, steps: Sequence[int]) -> dict[str, int]:
    """Where gripper commands `read` depart from `truth` over videos of `steps` transitions each:
    closes before the first close `truth` shows (the approach, where a close loses the object),
    and opens after it."""
    out = dict(early=0, approach=0, late=0, after=0)
    for start, end in itertools.pairwise(np.cumsum([0, *steps])):
        t, r = truth[start:end], read[start:end]
        first = int(np.argmax(t > 0)) if (t > 0).any() else len(t)
        out["early"] += int(np.sum(r[:first] > 0))
        out["approach"] += first
        out["late"] += int(np.sum(r[first:] < 0))
        out["after"] += len(t) - first
    return out


def pad_indices(bodies: Sequence[str]) -> list[int]:
    return [list(bodies).index(p) for p in PADS]


def pad_centres(points: np.ndarray, pads: Sequence[int]) -> np.ndarray:
    """(T, K, 2) arm positions -> (T, 2): the (column, row) midway between the finger pads."""
    return points[:, list(pads)].mean(1)


def crop_patches(frames: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(N, 3, 84, 84) frames and (N, 2) (column, row) centres -> (N, 3, CROP, CROP) patches around
    the nearest pixels, the border replicated where a patch leaves the frame."""
    half = CROP // 2
    padded = np.pad(frames, ((0, 0), (0, 0), (half, half), (half, half)), mode="edge")
    cells = np.rint(centres).astype(int).clip(0, IMAGE_SIZE - 1)
    return np.stack([padded[i, :, r : r + CROP, c : c + CROP] for i, (c, r) in enumerate(cells)])


class PatchBatches:
    """(patch around the finger pads, the state's opening) samples, one per frame; each patch's
    centre moves by up to `shift` px (whole pixels, each axis on its own)."""

    def __init__(self, episodes: Sequence[EpisodeRecord], points: Sequence[np.ndarray], pads: Sequence[int],
                 shift: int) -> None:  # fmt: skip
        if not episodes:
            raise UsageError("no episodes to train the opening reader on")
        self.frames = np.concatenate([ep.frames for ep in episodes])
        self.centres = np.concatenate([pad_centres(p, pads) for p in points])
        self.openings = np.concatenate([ep.states[: len(ep.frames), OPENING] for ep in episodes]).astype(np.float32)
        self.size, self.shift = len(self.frames), shift

    def batch(self, indices: np.ndarray, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        moved = self.centres[indices] + rng.integers(-self.shift, self.shift + 1, (len(indices), 2))
        return torch.from_numpy(crop_patches(self.frames[indices], moved)), torch.from_numpy(self.openings[indices])


def opening_loss(model: OpeningReader, patches: torch.Tensor, openings: torch.Tensor) -> torch.Tensor:
    return F.mse_loss(model(patches).float(), openings)


def read_openings(reader: OpeningReader, pads: Sequence[int], frames: np.ndarray, located: np.ndarray) -> np.ndarray:
    """(T, 3, 84, 84) frames of one video and (T, K, 2) where the arm is in them -> (T,) openings,
    each read around the located pads."""
    return predict(reader, crop_patches(frames, pad_centres(located, pads)))


def read_gripper(reader: OpeningReader, config: dict, frames: np.ndarray, located: np.ndarray) -> np.ndarray:
    """(T, 3, 84, 84) frames of one video and (T, K, 2) where the arm is in them -> (T-1,) gripper
    commands: the rule on the opening `reader` (of checkpoint `config`) reads."""
    opening = read_openings(reader, config["arch"]["pads"], frames, located)
    return gripper_from_opening(opening, float(config["arch"]["closed_below"]))


def label_with_opening(idm: KeypointIDM, reader: OpeningReader, config: dict, frames: np.ndarray) -> np.ndarray:
    """(T, 3, 84, 84) frames of one video -> (T-1, 4) pseudo-actions: the IDM's x, y, z, and the
    gripper `read_gripper` reads; each frame located once."""
    located = predict(idm, frames, fn=idm.locate)
    actions = actions_from_points(idm, located)
    actions[:, 3] = read_gripper(reader, config, frames, located)
    return actions


def load_opening(path: Path) -> tuple[OpeningReader, dict]:
    return load_prior_checkpoint(path, COMPONENT, "opening", network_of)


def check_locator(idm: object, path: Path, pads: Sequence[int]) -> KeypointIDM:
    """`idm` (loaded from `path`) if it locates the finger pads `pads` (indices of its keypoints);
    UsageError if not."""
    if not isinstance(idm, KeypointIDM) or idm.keypoints <= max(pads):
        raise UsageError(f"--idm {path}: the opening reader's patches are centred where a keypoint IDM locates "
                         "the finger pads; accepted: an IDM trained with --keypoints")  # fmt: skip
    return idm


def calibrate(read: np.ndarray, truth: np.ndarray) -> float:
    """The threshold of THRESHOLDS under which the read opening best agrees with the state's rule."""
    return max(THRESHOLDS, key=lambda t: float(np.mean((read < t) == (truth < CLOSED))))


def evaluate_opening(reader: OpeningReader, pads: Sequence[int], closed: float, idm: KeypointIDM,
                     val: Sequence[EpisodeRecord]) -> dict:  # fmt: skip
    """Held-out error of the openings read around the pads `idm` locates, overall and per source,
    and how the gripper commands of the rule on them depart from the rule on the state's."""
    metrics = {}
    read = [read_openings(reader, pads, ep.frames, predict(idm, ep.frames, fn=idm.locate)) for ep in val]
    for source in (None, *sorted({ep.source for ep in val})):
        chosen = [i for i, ep in enumerate(val) if source in (None, ep.source)]
        prefix = "val_" if source is None else f"val_{source}_"
        truth = np.concatenate([val[i].states[: len(val[i].frames), OPENING] for i in chosen])
        got = np.concatenate([read[i] for i in chosen])
        metrics[f"{prefix}opening_rms"] = float(np.sqrt(np.mean((got - truth) ** 2)))
        state_rule = np.concatenate([gripper_from_opening(val[i].states[: len(val[i].frames), OPENING], CLOSED)
                                     for i in chosen])  # fmt: skip
        read_rule = np.concatenate([gripper_from_opening(read[i], closed) for i in chosen])
        metrics[f"{prefix}rule_agreement"] = float(np.mean(state_rule == read_rule))
        departs = rule_departures(state_rule, read_rule, [val[i].steps for i in chosen])
        metrics[f"{prefix}early_close_rate"] = departs["early"] / max(departs["approach"], 1)
        metrics[f"{prefix}late_open_rate"] = departs["late"] / max(departs["after"], 1)
    return metrics


def run_opening(settings: OpeningSettings, stop_after: int | None = None, progress: bool = True) -> Path | None:
    """Train (or resume) the opening reader, calibrate and measure it, write its checkpoint folder;
    None if stopped early."""
    settings.check_paths()
    manifest = read_manifest(settings.data)
    episodes = load_episodes(settings.data, settings.sources)
    train, val = split_episodes(episodes, settings.val_fraction)
    from priorzoo.envs import MetaWorldEnv
    from priorzoo.tasks import get_task

    env = MetaWorldEnv(get_task(train[0].task), 0)
    bodies = env.arm_bodies
    env.close()
    pads = pad_indices(bodies)
    idm, idm_config = load_idm(settings.idm)
    check_locator(idm, settings.idm, pads)  # before the replay and the training: a wrong --idm fails at once
    points = replay_arm_keypoints(settings.data, train)
    batches = PatchBatches(train, points, pads, settings.shift)
    fingerprint = {"arch": {"network": "opening", "channels": settings.channels, "crop": CROP},
                   "data": manifest["command"], "shift": settings.shift,
                   "openings": hashlib.sha1(batches.openings.tobytes()).hexdigest()}  # fmt: skip
    model, result = train_network(settings, partial(OpeningReader, settings.channels), batches, opening_loss,
                                  label="opening", fingerprint=fingerprint, stop_after=stop_after,
                                  progress=progress)  # fmt: skip
    if not result.finished:
        return None
    centred = predict(model, crop_patches(batches.frames, batches.centres))  # the training frames, unmoved
    closed = calibrate(centred, batches.openings)
    metrics = {**evaluate_opening(model, pads, closed, idm, val), "train_loss": result.epoch_losses[-1],
               "train_rule_agreement": float(np.mean((centred < closed) == (batches.openings < CLOSED)))}  # fmt: skip
    arch = {"network": "opening", "channels": settings.channels, "size": settings.size, "image_size": IMAGE_SIZE,
            "pads": pads, "closed_below": closed}  # fmt: skip
    return ship_trained("opening", settings, model, result, Card(
        COMPONENT, "opening", arch, manifest["tasks"], chain(idm_config["train_command"], manifest["command"]), metrics,
        about=f"Finger-opening reader: how open the Sawyer's fingers are (Meta-World's state[{OPENING}], 1 fully "
              f"open) from a {CROP}x{CROP} patch of one 84x84 frame around the finger pads (priorzoo.nets."
              f"OpeningReader, {settings.channels} planes), and the gripper command of the rule on it: close "
              f"where the opening after the transition is below {closed:g} (calibrated on the training "
              f"episodes to the state's rule, closed below {CLOSED:g}), open elsewhere. Not a prior by itself: "
              "it labels the gripper of task videos for `priorzoo distill policy --opening PATH`, where a "
              f"keypoint IDM locates the pads. Data: {len(train)} training episodes ({batches.size} frames) of "
              f"{', '.join(settings.sources)} rollouts on {len(manifest['tasks'])} tasks, the patches centred on "
              f"the pads' replayed positions; {len(val)} held-out episodes measure it, centred where "
              f"{settings.idm} locates the pads. ",
        quality=f"Held-out opening RMS {metrics['val_opening_rms']:.4f}; the rule on it agrees with the state's "
                f"on {metrics['val_rule_agreement']:.1%} of the held-out transitions. Metrics: val_* on the held-out "
                "episodes (val_noisy_*, val_random_* per source); early_close_rate: closes before the first close "
                "the state shows, over those steps; late_open_rate: opens after it (priorzoo/distill/opening.py).",
        training={"train_frames": batches.size}))  # fmt: skip
