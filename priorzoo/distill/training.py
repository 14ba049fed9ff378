"""One resumable, seeded supervised training loop for every learned prior (Table 1's recipe).

AdamW (weight decay), a cosine learning-rate schedule over all optimizer steps, gradient norm
clipping, minibatches of a fixed size; random-shift augmentation (DrQ's: pad by replicating the
border, crop back at a random offset) is the batch builder's business.

Determinism: the model is initialised from `seed`; epoch e visits the samples in the order
`default_rng([seed, e]).permutation(n)`, and batch b of epoch e draws its augmentation from
`default_rng([seed, e, b])`. So where the run stopped does not matter: a resumed run computes the
same batches, and ends with the same weights, as an uninterrupted one (on the same machine and
thread count).

Resume: `<work>/train_state.pt` (model, optimizer, schedule, position, loss history, wall time)
is saved atomically every `checkpoint_every_s` seconds and at every epoch's end; a rerun with the
same settings continues from it, one with other settings is refused. `stop_after` ends this
invocation after that many more steps (the state saved), for splitting a long training.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from torch import nn

from priorzoo.config import check_device
from priorzoo.distill.settings import FitSettings
from priorzoo.errors import UsageError
from priorzoo.files import save_torch

STATE_FILE = "train_state.pt"


class Batches(Protocol):
    """Training samples: `size` of them; `batch(indices, rng)` gives the tensors `loss` takes."""

    size: int

    def batch(self, indices: np.ndarray, rng: np.random.Generator) -> tuple[torch.Tensor, ...]: ...


@dataclass
class FitResult:
    steps: int
    total_steps: int
    epoch_losses: list[float] = field(default_factory=list)
    wall_s: float = 0.0
    current: list[float] = field(default_factory=list)  # losses of the epoch in progress

    @property
    def finished(self) -> bool:
        return self.steps >= self.total_steps


def random_shift(frames: np.ndarray, pad: int, rng: np.random.Generator) -> np.ndarray:
    """Shift each (C, H, W) image of a batch by up to `pad` pixels, replicating the border."""
    return shift_images(frames, pad, *shift_offsets(len(frames), pad, rng)) if pad else frames


def shift_offsets(n: int, pad: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(dy, dx) crop offsets in [0, 2 * pad] of `n` images: image i moves by (pad - dy, pad - dx)."""
    return tuple(rng.integers(0, 2 * pad + 1, size=(2, n)))


def shift_images(frames: np.ndarray, pad: int, dy: np.ndarray, dx: np.ndarray) -> np.ndarray:
    _, _, h, w = frames.shape
    padded = np.pad(frames, ((0, 0), (0, 0), (pad, pad), (pad, pad)), mode="edge")
    return np.stack([padded[i, :, dy[i] : dy[i] + h, dx[i] : dx[i] + w] for i in range(len(frames))])


class FrameBatches:
    """(frame, task index, target) samples, each frame shifted on its own."""

    def __init__(self, frames: np.ndarray, task_ids: np.ndarray, targets: np.ndarray, shift: int) -> None:
        assert len(frames) == len(task_ids) == len(targets)
        self.frames, self.task_ids, self.targets = frames, task_ids.astype(np.int64), targets.astype(np.float32)
        self.size, self.shift = len(frames), shift

    def batch(self, indices: np.ndarray, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        frames = random_shift(self.frames[indices], self.shift, rng)
        return (torch.from_numpy(frames), torch.from_numpy(self.task_ids[indices]),
                torch.from_numpy(self.targets[indices]))


def fit(
    model: nn.Module,
    data: Batches,
    loss: Callable[..., torch.Tensor],
    settings: FitSettings,
    work: Path,
    *,
    label: str,
    fingerprint: dict,
    stop_after: int | None = None,
    checkpoint_every_s: float = 60.0,
    progress: bool = True,
) -> FitResult:
    """Train `model` in place (resuming from `work`), `loss(model, *batch)` per step.

    `fingerprint`: what else must match for a saved state to be continued (data, architecture)."""
    settings.check()
    device = check_device(settings.device, settings.bf16)
    model.to(device)
    if settings.bf16:
        model.to(memory_format=torch.channels_last)
    per_epoch = max(1, data.size // settings.batch_size)  # full batches only (BatchNorm), all data if fewer
    total = settings.epochs * per_epoch
    optimizer = torch.optim.AdamW(model.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=total)
    identity = {"settings": asdict(settings), "fingerprint": fingerprint, "samples": data.size}
    result = FitResult(0, total)
    work = Path(work)
    state_file = work / STATE_FILE
    if state_file.is_file():
        state = torch.load(state_file, map_location=device, weights_only=True)
        if state["identity"] != identity:
            raise UsageError(f"'{work}' holds a training with other settings or data; use another --work "
                             "(or delete it to start over)")  # fmt: skip
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        schedule.load_state_dict(state["schedule"])
        result = FitResult(state["steps"], total, state["epoch_losses"], state["wall_s"], state["current"])
        if progress and not result.finished:
            print(f"[{label}] resuming at step {result.steps}/{total} from {state_file}", file=sys.stderr, flush=True)
    work.mkdir(parents=True, exist_ok=True)

    def save() -> None:
        state = {"identity": identity, "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                 "schedule": schedule.state_dict(), "steps": result.steps, "epoch_losses": result.epoch_losses,
                 "wall_s": result.wall_s, "current": result.current}  # fmt: skip
        save_torch(state_file, state)

    model.train()
    start = last_save = last_print = time.perf_counter()
    wall0, steps0 = result.wall_s, result.steps
    while not result.finished and (stop_after is None or result.steps - steps0 < stop_after):
        epoch, b = divmod(result.steps, per_epoch)
        order = np.random.default_rng([settings.seed, epoch]).permutation(data.size)
        batch = data.batch(order[b * settings.batch_size : (b + 1) * settings.batch_size],
                           np.random.default_rng([settings.seed, epoch, b]))  # fmt: skip
        batch = tuple(_to_device(t, device, settings.bf16) for t in batch)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=settings.bf16):
            value = loss(model, *batch)
        optimizer.zero_grad(set_to_none=True)
        value.float().backward()
        if settings.grad_clip > 0:
            nn.utils.clip_grad_norm_(model.parameters(), settings.grad_clip)
        optimizer.step()
        schedule.step()
        result.steps += 1
        result.current.append(value.item())
        if not math.isfinite(result.current[-1]):
            raise RuntimeError(f"[{label}] loss became {result.current[-1]} at step {result.steps}")
        now = time.perf_counter()
        result.wall_s = wall0 + now - start
        epoch_done = result.steps % per_epoch == 0
        recent = float(np.mean(result.current[-20:]))
        if epoch_done:
            result.epoch_losses.append(float(np.mean(result.current)))
            result.current = []
        if progress and (epoch_done or now - last_print > 15):
            last_print = now
            rate = (result.steps - steps0) * settings.batch_size / (now - start)
            eta = (total - result.steps) * settings.batch_size / max(rate, 1e-9)
            print(f"[{label}] epoch {epoch + 1}/{settings.epochs}  step {result.steps}/{total}  "
                  f"loss {recent:.4f}  {rate:.0f} samples/s  eta {eta / 60:.1f} min",
                  file=sys.stderr, flush=True)  # fmt: skip
        if epoch_done or now - last_save > checkpoint_every_s or result.finished:
            save()
            last_save = now
    if not result.finished:  # --stop-after: the state is saved, a rerun continues from it
        save()
        print(f"[{label}] stopped at step {result.steps}/{result.total_steps}; re-run to continue")
    model.eval()
    model.to(memory_format=torch.contiguous_format)
    return result


def _to_device(t: torch.Tensor, device: torch.device, channels_last: bool) -> torch.Tensor:
    t = t.to(device)
    return t.contiguous(memory_format=torch.channels_last) if channels_last and t.dim() == 4 else t


def predict(model: nn.Module, *arrays: np.ndarray, fn: Callable[..., torch.Tensor] | None = None,
            batch: int = 256) -> np.ndarray:  # fmt: skip
    """`fn(*tensors)` (default: `model`) over aligned numpy arrays in chunks, without autograd, as
    one numpy array; the chunks go to the device `model` is on (where `fit` left it)."""
    fn = fn or model
    device = next(model.parameters()).device
    out = []
    with torch.no_grad():
        for i in range(0, len(arrays[0]), batch):
            chunk = (torch.as_tensor(np.ascontiguousarray(a[i : i + batch])).to(device) for a in arrays)
            out.append(fn(*chunk).float().cpu().numpy())
    return np.concatenate(out)
