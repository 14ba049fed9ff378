"""The settings of the training pipelines (`priorzoo distill idm / opening / policy / success / vip / progress`),
each written once: a dataclass field, whose metadata (`option`) is what its command-line option
says and checks. priorzoo.distill.cli builds every command's options from these fields, and
`pipeline.command` writes them back as the exact command line; a new option is one field.

Light on purpose (no torch, no numpy): the CLI imports this module to build its commands.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from priorzoo.checks import NON_NEGATIVE, POSITIVE, SEED, bounded, one_of, writable_dir, writable_file
from priorzoo.errors import UsageError
from priorzoo.paths import SHIPPED_IN_CHECKOUT

SOURCES = ("noisy", "random")  # the episode sources of a data directory (priorzoo distill data)


@dataclass(frozen=True)
class Option:
    """What a field's command-line option says and checks (see `option`)."""

    help: str
    check: Callable | None = None
    flag: str | None = None
    default: Any = None
    parse: Callable[[str], Any] | None = None


def option(help: str, check: Callable | None = None, *, flag: str | None = None, default: Any = None,
           parse: Callable[[str], Any] | None = None) -> dict[str, Option]:  # fmt: skip
    """Field metadata: the option's `help`; `check`, a typer callback on its value (priorzoo.checks:
    one line and exit code 2 for a bad one); `flag`, its name when not --NAME (a bool's is
    --NAME/--no-NAME); `default`, the one the command line shows (else the option is left out
    unless given, and the field's own default applies); `parse`, from the text typed (the option
    is then text)."""
    return {"option": Option(help, check, flag, default, parse)}


def option_of(f: dataclasses.Field) -> Option:
    return f.metadata["option"]


def _window(value: int | None) -> int | None:
    from priorzoo.nets import check_window  # imports torch: only for a --window given

    return value if value is None else check_window(value)


def _readout(value: str | None) -> str | None:
    from priorzoo.nets import check_readout  # imports torch: only for a --readout given

    return value if value is None else check_readout(value)


def _sources(text: str) -> tuple[str, ...]:
    return tuple(s.strip() for s in text.split(","))


def redefault(cls: type, name: str, default: Any) -> Any:
    """The field `name` of settings `cls`, its option included, with another default."""
    return field(default=default, metadata=cls.__dataclass_fields__[name].metadata)


# options two pipelines share
DATA = option("a data directory of `priorzoo distill data`", default=Path("runs/distill/data"))
VIDEOS = option("a video folder (<task>/<id>/000.png... or <task>/<id>.mp4) or a data directory",
                default=Path("runs/distill/videos"))  # fmt: skip
EPISODE_SOURCES = option("comma-separated episode sources: noisy, random", parse=_sources)


@dataclass(frozen=True)
class FitSettings:
    """What the training loop reads (priorzoo.distill.training.fit); a saved state resumes only
    under the same ones."""

    epochs: int
    lr: float
    batch_size: int = 256
    weight_decay: float = 1e-4
    grad_clip: float = 1.0  # max gradient norm; 0: no clipping
    seed: int = 0
    bf16: bool = False  # bf16 autocast + channels_last: 2-4x on CPUs with AMX (FACTS.md)
    device: str = "cpu"

    def check(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.lr <= 0:
            raise UsageError(f"epochs, batch size and learning rate must be positive ({self})")


@dataclass(frozen=True, kw_only=True)
class TrainSettings:
    """The options every pipeline takes; a pipeline's settings extend it."""

    out: Path = field(metadata=option("checkpoint folder to write"))
    work: Path | None = field(default=None, metadata=option("training state (resumed); default runs/distill/<out's name>"))
    size: str = field(default="cpu", metadata=option("paper (128 planes), cpu (32) or small (16)"))
    epochs: int = field(metadata=option("passes over the training samples", POSITIVE))
    batch_size: int = field(default=256, metadata=option("minibatch size (Table 1: 256)", POSITIVE))
    lr: float = field(metadata=option("AdamW learning rate, cosine-decayed to 0", bounded(0, above=True)))
    weight_decay: float = field(default=1e-4, metadata=option("AdamW weight decay (Table 1: 1e-4)", NON_NEGATIVE))
    grad_clip: float = field(default=1.0, metadata=option("max gradient norm (Table 1: 1; 0: no clipping)", NON_NEGATIVE))
    shift: int = field(default=4, metadata=option("random-shift augmentation in pixels (0: off)", NON_NEGATIVE))
    val_fraction: float = field(default=0.2, metadata=option("fraction of episodes per task held out",
                                                             bounded(0, 1, below=True)))  # fmt: skip
    seed: int = field(default=0, metadata=option("initialisation, sample order and augmentation", SEED))
    bf16: bool = field(default=False, metadata=option("bf16 autocast + channels_last (2-4x on AMX CPUs)"))
    device: str = field(default="cpu", metadata=option("cpu, cuda, cuda:1, ..."))

    @property
    def work_dir(self) -> Path:
        return self.work or Path("runs") / "distill" / Path(self.out).name

    @property
    def channels(self) -> int:
        from priorzoo.nets import check_size  # imports torch

        return check_size(self.size)

    def check_paths(self) -> None:
        """Before any data is read: the checkpoint folder and the work folder must be writable,
        the device one this machine has."""
        from priorzoo.config import check_device  # imports torch

        check_device(self.device, self.bf16)
        writable_dir(self.out, "checkpoint folder")
        writable_dir(self.work_dir, "work folder")

    def fit_settings(self) -> FitSettings:
        return FitSettings(**{f.name: getattr(self, f.name) for f in dataclasses.fields(FitSettings)})

    def training_record(self) -> dict:
        """The settings as JSON-able values, for the checkpoint config."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}


@dataclass(frozen=True, kw_only=True)
class PriorSettings(TrainSettings):
    """A pipeline whose network is a prior: it is measured with evaluate_prior once trained."""

    eval_episodes: int = field(default=20, metadata=option("evaluate_prior episodes per task once trained (0: skip)",
                                                           NON_NEGATIVE))  # fmt: skip
    report_csv: Path | None = field(default=None, metadata=option("also merge the quality rows into this CSV"))

    def check_paths(self) -> None:
        super().check_paths()
        if self.report_csv is not None:
            writable_file(self.report_csv, "quality CSV")


@dataclass(frozen=True, kw_only=True)
class IDMSettings(TrainSettings):
    data: Path = field(metadata=DATA)
    out: Path = redefault(TrainSettings, "out", SHIPPED_IN_CHECKOUT / "idm-cpu")
    sources: tuple[str, ...] = field(default=SOURCES, metadata=EPISODE_SOURCES)
    epochs: int = redefault(TrainSettings, "epochs", 50)  # Table 1
    lr: float = redefault(TrainSettings, "lr", 1e-4)  # Table 1
    window: int = field(default=2, metadata=option(
        "frames around each transition it reads: 2 is the paper's (o_t, o_{t+1}); even, >= 2", _window))
    keypoints: bool = field(default=False, metadata=option(  # nets.KeypointIDM
        "learn where the arm's 17 bodies are in each frame (from the sim) and read a_t from their motion"))
    test_shift: int = field(default=0, metadata=option(
        "with --keypoints: locate each frame as the mean over it and its 4 copies moved this many px (0: once)"))


@dataclass(frozen=True, kw_only=True)
class OpeningSettings(TrainSettings):
    data: Path = field(metadata=DATA)
    idm: Path = field(default=SHIPPED_IN_CHECKOUT / "idm-keypoints-cpu", metadata=option(
        "a keypoint IDM: where it locates the finger pads centres the held-out patches (as when labelling)"))
    out: Path = redefault(TrainSettings, "out", SHIPPED_IN_CHECKOUT / "opening-cpu")
    sources: tuple[str, ...] = field(default=SOURCES, metadata=EPISODE_SOURCES)
    epochs: int = redefault(TrainSettings, "epochs", 10)
    lr: float = redefault(TrainSettings, "lr", 1e-3)
    shift: int = redefault(TrainSettings, "shift", 2)  # moves the patch's centre: the locator's error is ~1 px


@dataclass(frozen=True, kw_only=True)
class PolicySettings(PriorSettings):
    videos: Path = field(metadata=VIDEOS)
    idm: Path = field(default=SHIPPED_IN_CHECKOUT / "idm-keypoints-cpu", metadata=option("IDM checkpoint folder"))
    opening: Path | None = field(default=None, metadata=option(
        "an opening reader (priorzoo distill opening): the gripper labels from the fingers' opening it reads, "
        "closed after the transition: close, else open (the IDM's x, y, z stay)"))
    labels: str = field(default="idm", metadata=option(
        "idm: the IDM's pseudo-actions (the paper's); true: the videos' recorded actions, the pipeline's "
        "upper bound for diagnosis (a data directory's videos have them), not a distilled prior",
        one_of("idm", "true"), default="idm"))
    successful_only: bool = field(default=False, metadata=option(
        "train on the videos that reach the task's success only (a data directory's success flags; "
        "a folder of videos made elsewhere counts as successful)"))
    readout: str = field(default="pool", metadata=option(
        "pool: the paper's 2x2 average pooling; keypoints: also where each plane of the 21x21 map peaks "
        "(a spatial soft-argmax)", _readout))
    out: Path = redefault(TrainSettings, "out", SHIPPED_IN_CHECKOUT / "distilled-cpu")
    epochs: int = redefault(TrainSettings, "epochs", 300)  # Table 1
    lr: float = redefault(TrainSettings, "lr", 5e-4)  # Table 1


@dataclass(frozen=True, kw_only=True)
class SuccessSettings(PriorSettings):
    data: Path = field(metadata=DATA)
    out: Path = redefault(TrainSettings, "out", SHIPPED_IN_CHECKOUT / "success-classifier-cpu")
    sources: tuple[str, ...] = field(default=SOURCES, metadata=EPISODE_SOURCES)
    epochs: int = redefault(TrainSettings, "epochs", 20)
    lr: float = redefault(TrainSettings, "lr", 5e-4)  # the policy's (same network); the paper gives none for this model
    max_fn: float | None = field(default=None, metadata=option(  # None: minimise FP + FN
        "choose the threshold with the fewest false positives whose held-out FN rate is at most this "
        "(default: minimise FP + FN rate)", bounded(0, 1)))


@dataclass(frozen=True, kw_only=True)
class VIPSettings(PriorSettings):
    videos: Path = field(metadata=VIDEOS)
    out: Path = redefault(TrainSettings, "out", SHIPPED_IN_CHECKOUT / "vip-indomain-cpu")
    embed_dim: int = field(default=64, metadata=option("embedding size", POSITIVE))
    gamma: float = field(default=0.98, metadata=option("VIP's discount", bounded(0, 1, above=True)))
    epochs: int = redefault(TrainSettings, "epochs", 10)
    batch_size: int = redefault(TrainSettings, "batch_size", 64)
    lr: float = redefault(TrainSettings, "lr", 1e-4)  # VIP's (Adam: weight decay 0)
    weight_decay: float = redefault(TrainSettings, "weight_decay", 0.0)


@dataclass(frozen=True, kw_only=True)
class ProgressSettings(PriorSettings):
    videos: Path = field(metadata=VIDEOS)
    out: Path = redefault(TrainSettings, "out", SHIPPED_IN_CHECKOUT / "progress-cpu")
    embed_dim: int = field(default=64, metadata=option("embedding size", POSITIVE))
    scale: float = field(default=4.0, metadata=option(
        "the value's span along a video: ||phi(o_t) - phi(g)|| is trained towards scale x (1 - t/T)",
        bounded(0, above=True)))
    epochs: int = redefault(TrainSettings, "epochs", 20)
    batch_size: int = redefault(TrainSettings, "batch_size", 128)
    lr: float = redefault(TrainSettings, "lr", 3e-4)


@dataclass(frozen=True, kw_only=True)
class Invocation:
    """How one call of a training command runs, beside what it trains: neither a setting nor part
    of the command its checkpoint records."""

    stop_after: int | None = field(default=None, metadata=option(
        "stop after this many steps (state saved; re-run to continue)", POSITIVE))
    threads: int = field(default=1, metadata=option("torch threads", POSITIVE, default=1))


@dataclass(frozen=True, kw_only=True)
class IDMInvocation(Invocation):
    measure_only: bool = field(default=False, metadata=option(
        "do not train: measure the network --out holds from these same options (e.g. with another --test-shift)",
        flag="--measure-only"))


def _plain(value):
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, tuple):
        return list(value)
    return value
