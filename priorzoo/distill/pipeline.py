"""What the training pipelines share: their exact command, their tail, quality, shipping.

- `command(name, settings)` renders a pipeline's settings (priorzoo.distill.settings) back as the
  exact `priorzoo distill NAME ...` line (every option explicit, so a later change of a default
  cannot change what it re-creates);
- `train_network` and `ship_trained`, the tail every pipeline ends with: the network initialised from the
  seed and fitted (resumed from the work dir), then its checkpoint folder: the card's description
  (the pipeline's own words around the training recipe), the config (the exact command, finite
  metrics, the training record), shipped and, for a prior, measured;
- `quality_rows`: `evaluate_prior` on each task, cached in the work dir (a rerun does not
  re-measure) and, if asked, merged into a report CSV (e.g. reports/learned_priors/quality.csv);
- `quality_metrics`: those rows as the checkpoint's `metrics` (means over tasks) and
  `task_metrics` (per task), finite numbers only (a config refuses NaN);
- `ship`: `save_prior_checkpoint`, then `sync_cards` when the folder is a shipped one (under
  priorzoo/shipped/), so model_cards/<name>.md follows; `ship_measured` ships, measures the folder
  through the registry (`build_prior("KIND=NAME@out")`, as a user would) and ships again.

Training state lives apart from the shipped folder, in `--work` (default runs/distill/<name>):
the shipped folder holds exactly the three Hub files.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np
import torch
from torch import nn

from priorzoo.cards import CARDS_DIR, save_prior_checkpoint, sync_cards
from priorzoo.distill.settings import PriorSettings, TrainSettings
from priorzoo.distill.training import Batches, FitResult, fit
from priorzoo.paths import SHIPPED_IN_CHECKOUT as CHECKPOINTS_ROOT

QUALITY_CACHE = "quality.csv"
Net = TypeVar("Net", bound=nn.Module)


def command(name: str, settings: TrainSettings) -> str:
    parts = [f"priorzoo distill {name}"]
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        flag = "--" + f.name.replace("_", "-")
        if value is None:
            continue
        if isinstance(value, bool):
            parts.append(flag if value else f"--no-{flag[2:]}")
        else:
            parts.append(f"{flag} {_text(value)}")
    return " ".join(parts)


def chain(*commands: str) -> str:
    """Commands joined with ' && ', each step once (a shared data step is not repeated), empty
    ones left out."""
    steps: list[str] = []
    for c in commands:
        for step in c.split(" && "):
            if step and step not in steps:
                steps.append(step)
    return " && ".join(steps)


def seeded(seed: int, build: Callable[[], Net]) -> Net:
    """`build()` initialised from `seed`: the same network on every run of the same settings."""
    torch.manual_seed(seed)
    return build()


def train_network(settings: TrainSettings, build: Callable[[], Net], data: Batches, loss: Callable[..., torch.Tensor], *,
                  label: str, fingerprint: dict, stop_after: int | None = None, progress: bool = True
                  ) -> tuple[Net, FitResult]:  # fmt: skip
    """The network `build` makes, seeded, fitted to `data` (resumed from the work dir; `fingerprint`:
    what else a saved state must match, priorzoo.distill.training.fit)."""
    model = seeded(settings.seed, build)
    return model, fit(model, data, loss, settings.fit_settings(), settings.work_dir, label=label,
                      fingerprint=fingerprint, stop_after=stop_after, progress=progress)  # fmt: skip


@dataclass(frozen=True)
class Card:
    """What a pipeline says of the network it trained, for `ship_trained`."""

    kind: str
    name: str
    arch: dict
    tasks: Sequence[str]
    data_command: str  # the command(s) that made its data ('' for data made elsewhere)
    metrics: dict
    about: str  # the description before the training recipe: the network and its data
    quality: str  # after it: how it is measured, what its metrics are
    training: dict = field(default_factory=dict)  # more of the training record (sample counts, ...)
    batch: str = ""  # what a batch holds, after its size (e.g. " samples x 4 frames")
    recipe: str = ""  # more of the recipe, before the augmentation (e.g. "positives weighted x3.0, ")
    columns: Sequence[str] = ()  # the evaluate_prior columns of its quality once shipped; none: not measured
    pooled: Callable[[list[dict]], dict] | None = None  # more metrics from those rows


def training_sentence(settings: TrainSettings, result: FitResult, batch: str = "", recipe: str = "") -> str:
    return (f"Training: AdamW lr {settings.lr:g}, weight decay {settings.weight_decay:g}, cosine schedule, "
            f"grad clip {settings.grad_clip:g}, batch {settings.batch_size}{batch}, {settings.epochs} epochs "
            f"({result.total_steps} steps), {recipe}random shift {settings.shift} px, "
            f"{'bf16 autocast' if settings.bf16 else 'fp32'}, {result.wall_s / 60:.1f} min on {settings.device}. ")


def ship_trained(name: str, settings: TrainSettings, model: nn.Module, result: FitResult, card: Card,
                 progress: bool = True) -> Path:  # fmt: skip
    """The checkpoint folder of `priorzoo distill NAME`'s trained network (`ship`; `ship_measured`
    for a prior, with `card.columns`)."""
    config = {
        "kind": card.kind, "name": card.name, "arch": card.arch, "tasks": list(card.tasks),
        "train_command": chain(card.data_command, command(name, settings)), "metrics": finite(card.metrics),
        "description": card.about + training_sentence(settings, result, card.batch, card.recipe) + card.quality,
        "training": {**settings.training_record(), **card.training, "steps": result.total_steps,
                     "wall_s": round(result.wall_s, 1), "epoch_losses": result.epoch_losses},
    }  # fmt: skip
    if not card.columns:
        return ship(settings.out, model, config)
    return ship_measured(settings.out, model, config, card.columns, settings, progress, card.pooled)


def quality_rows(spec: str, tasks: Sequence[str], settings: PriorSettings, progress: bool = True) -> list[dict]:
    """One `evaluate_prior` row per task (none when eval_episodes is 0)."""
    from priorzoo.priors.quality import KEY, EnvCache, evaluate_prior, load_rows, save_rows

    episodes, seed = settings.eval_episodes, settings.seed
    if episodes == 0:
        return []
    cache = settings.work_dir / QUALITY_CACHE
    have = {tuple(str(r[k]) for k in KEY): r for r in load_rows(cache).to_dict("records")} if cache.is_file() else {}
    rows = []
    with EnvCache(seed) as envs:
        for task in tasks:
            row = have.get((spec, task, str(episodes), str(seed)))
            if row is None:
                row = evaluate_prior(spec, task, episodes, seed, envs=envs, progress=progress)
                save_rows(cache, [row])
            envs.release(task)
            rows.append(row)
    if settings.report_csv is not None:
        save_rows(settings.report_csv, rows)
    return rows


def quality_metrics(rows: Sequence[dict], columns: Sequence[str]) -> tuple[dict, dict]:
    """(`mean_<column>` over tasks, {task: {column: value}}), non-finite values left out."""
    per_task = {r["task"]: finite({c: r[c] for c in columns}) for r in rows}
    means = {}
    for c in columns:
        values = [float(r[c]) for r in rows if _finite(r[c])]
        if values:
            means[f"mean_{c}"] = float(np.mean(values))
    return means, per_task


def ship(out: Path, module: nn.Module, config: dict) -> Path:
    folder = save_prior_checkpoint(out, module, config)
    if CHECKPOINTS_ROOT.resolve() in Path(out).resolve().parents:
        sync_cards(CHECKPOINTS_ROOT, CARDS_DIR)
    return folder


def ship_measured(out: Path, module: nn.Module, config: dict, columns: Sequence[str], settings: PriorSettings,
                  progress: bool = True, pooled: Callable[[list[dict]], dict] | None = None) -> Path:  # fmt: skip
    """Ship, measure the shipped folder as a prior on its tasks, ship again with the quality (and
    the finite ones of the `pooled` metrics of its rows)."""
    ship(out, module, config)
    rows = quality_rows(f"{config['kind']}={config['name']}@{out}", config["tasks"], settings, progress)
    means, per_task = quality_metrics(rows, columns)
    more = finite(pooled(rows)) if pooled is not None and rows else {}
    config = {**config, "metrics": {**config["metrics"], **means, **more}}
    if per_task:
        config["task_metrics"] = per_task
    return ship(out, module, config)


def finite(metrics: dict) -> dict:
    return {k: float(v) for k, v in metrics.items() if _finite(v)}


def _finite(v) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def _text(value) -> str:
    if isinstance(value, float):
        return np.format_float_positional(value, trim="-")
    if isinstance(value, (tuple, list)):
        return ",".join(map(str, value))
    return str(value)
