"""The Hub-ready checkpoint folder of a torch-module-backed prior, and its model card.

A folder holds exactly three files, and is what `priorzoo publish` uploads, byte for byte:

    config.json        what the prior is (see below), written with sorted keys
    model.safetensors  the module's state_dict (safetensors only: a pickle is never loaded)
    README.md          the model card: YAML metadata (library, tags, license, tasks,
                       model-index eval results) + what it is, how it was trained, how to use it

config.json fields (`validate_config` checks them; unknown extra fields are kept):

    format          "priorzoo-prior"            (set by save)
    format_version  1                           (set by save; newer versions are refused)
    kind            "policy" | "value" | "success"
    name            the registry provider that loads it, e.g. "distilled" (spec KIND=NAME@...)
    arch            dict: the hyperparameters `build(config)` needs to rebuild the module
    tasks           list of task names it was trained for
    train_command   the exact command that produced it
    metrics         dict name -> number: measured quality over all its tasks (may be empty)
    task_metrics    optional dict task -> {name -> number}: measured quality per task
    license         optional, default "mit" (e.g. "cc-by-nc-4.0" for weights derived from VIP)
    description     optional, one paragraph for the card
    hub_repo        optional "ORG/NAME": where it is published (the card's usage line names it)

Loading is strict: the module `build(config)` returns must have exactly the checkpoint's keys
and shapes, else a UsageError names the missing, unexpected and mismatched keys. A provider
loads its checkpoint with `load_prior_checkpoint(source, kind, name, build)`; a source from the
Hub (`hf:ORG/NAME@REV`) arrives here as the downloaded snapshot folder (priorzoo.hub).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import nn

from priorzoo.checks import existing_dir
from priorzoo.errors import UsageError
from priorzoo.files import atomic_write, load_strict, torch_file_format
from priorzoo.priors.base import KINDS

FORMAT = "priorzoo-prior"
FORMAT_VERSION = 1
CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
CARD_NAME = "README.md"
FILES = (CONFIG_NAME, WEIGHTS_NAME, CARD_NAME)  # the folder that is uploaded, in this order
PICKLE_SUFFIXES = (".bin", ".pt", ".pth", ".pkl", ".pickle", ".ckpt")
DEFAULT_LICENSE = "mit"
REQUIRED = ("kind", "name", "arch", "tasks", "train_command", "metrics")
COMPONENT = "component"  # a network priors are built from (the inverse dynamics model), not a prior
CHECKPOINT_KINDS = (*KINDS, COMPONENT)
KIND_WORDS = {"policy": "policy prior M_pi(s|T)", "value": "value prior M_V(s|T)",
              "success": "success-reward prior M_R(s|T)", COMPONENT: "building block of priors"}  # fmt: skip
KIND_OUTPUT = {"policy": "an action in [-1, 1]^4", "value": "a scalar value",
               "success": "a 0/1 success flag", COMPONENT: "what its description says"}  # fmt: skip


# ---- config -----------------------------------------------------------------------------------
def validate_config(config: Any, kind: str | None = None, name: str | None = None, where: str = "config") -> dict:
    """Check a checkpoint config (and, if given, that it is a `kind` prior of provider `name`)."""
    if not isinstance(config, dict):
        raise UsageError(f"{where}: expected a JSON object, got {type(config).__name__}")
    if config.get("format", FORMAT) != FORMAT:
        raise UsageError(f"{where}: format '{config.get('format')}' is not a priorzoo prior checkpoint ('{FORMAT}')")
    version = config.get("format_version", FORMAT_VERSION)
    if not isinstance(version, int) or version > FORMAT_VERSION or version < 1:
        raise UsageError(f"{where}: format_version {version!r} not supported (this priorzoo reads up to {FORMAT_VERSION})")
    missing = [k for k in REQUIRED if k not in config]
    if missing:
        raise UsageError(f"{where}: missing field(s) {', '.join(missing)} (required: {', '.join(REQUIRED)})")
    if config["kind"] not in CHECKPOINT_KINDS:
        raise UsageError(f"{where}: kind '{config['kind']}' is not one of {', '.join(CHECKPOINT_KINDS)}")
    if not isinstance(config["name"], str) or not config["name"]:
        raise UsageError(f"{where}: name must be the provider's name, a non-empty string")
    if not isinstance(config["arch"], dict):
        raise UsageError(f"{where}: arch must be a dict of hyperparameters")
    tasks = config["tasks"]
    if not isinstance(tasks, list) or not tasks or not all(isinstance(t, str) and t for t in tasks):
        raise UsageError(f"{where}: tasks must be a non-empty list of task names")
    if not isinstance(config["train_command"], str) or not config["train_command"].strip():
        raise UsageError(f"{where}: train_command must be the exact command that trained it")
    _check_metrics(config["metrics"], f"{where}: metrics")
    task_metrics = config.get("task_metrics", {})
    if not isinstance(task_metrics, dict):
        raise UsageError(f"{where}: task_metrics must be a dict task -> {{metric: number}}")
    for task, metrics in task_metrics.items():
        _check_metrics(metrics, f"{where}: task_metrics[{task!r}]")
    for key in ("license", "description", "hub_repo"):
        if key in config and not isinstance(config[key], str):
            raise UsageError(f"{where}: {key} must be a string")
    if kind is not None and config["kind"] != kind:
        raise UsageError(f"{where} is a {config['kind']} prior ({config['kind']}={config['name']}), not a {kind} prior")
    if name is not None and config["name"] != name:
        raise UsageError(f"{where} is for the {config['kind']} prior '{config['name']}', not '{name}'")
    return config


def _check_metrics(metrics: Any, where: str) -> None:
    if not isinstance(metrics, dict):
        raise UsageError(f"{where} must be a dict name -> number")
    for key, value in metrics.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise UsageError(f"{where}[{key!r}] = {value!r} is not a finite number")


def require_task(config: dict, task: str, where: str = "checkpoint") -> None:
    """Refuse a checkpoint trained for other tasks (a provider calls this with its task)."""
    if task not in config["tasks"]:
        raise UsageError(f"{where} was trained for {', '.join(config['tasks'])}, not {task}")


def read_config(folder: Path, kind: str | None = None, name: str | None = None) -> dict:
    path = Path(folder) / CONFIG_NAME
    if not path.is_file():
        raise UsageError(f"'{folder}' is not a prior checkpoint folder (no {CONFIG_NAME})")
    try:
        config = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UsageError(f"'{path}' is not valid JSON: {e}") from None
    return validate_config(config, kind, name, where=f"checkpoint '{folder}'")


def config_text(config: dict) -> str:
    return json.dumps(config, indent=2, sort_keys=True) + "\n"


# ---- save / load ------------------------------------------------------------------------------
def save_prior_checkpoint(folder: str | os.PathLike, module: nn.Module, config: dict, card: str | None = None) -> Path:
    """Write config.json, model.safetensors and README.md (card, default `render_card(config)`).

    `format`/`format_version` are filled in; the config is validated first. Returns the folder.
    Other files already in the folder are left alone: they are not part of the checkpoint, never
    loaded and never uploaded.
    """
    from safetensors.torch import save_file

    config = validate_config({"format": FORMAT, "format_version": FORMAT_VERSION, **config})
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in module.state_dict().items()}
    if not tensors:
        raise UsageError("the module has no parameters or buffers to save")
    # one metadata key only: safetensors writes metadata in hash-map order, so several keys would
    # make the bytes (and the published sha256) differ between two saves of the same weights
    atomic_write(folder / WEIGHTS_NAME, lambda p: save_file(tensors, str(p), metadata={"format": "pt"}))
    atomic_write(folder / CONFIG_NAME, config_text(config))
    text = render_card(config) if card is None else card
    atomic_write(folder / CARD_NAME, text)
    return folder


def load_prior_checkpoint(
    folder: str | os.PathLike,
    kind: str,
    name: str | None,
    build: Callable[[dict], nn.Module],
) -> tuple[nn.Module, dict]:
    """Rebuild the module with `build(config)` and load the weights strictly; eval mode, CPU."""
    folder = Path(folder)
    if folder.is_file():
        if folder.suffix in PICKLE_SUFFIXES or _is_torch_file(folder):
            raise UsageError(f"'{folder}' is a pickle; priorzoo loads only {WEIGHTS_NAME} in a checkpoint folder")
        raise UsageError(f"'{folder}' is a file; a prior checkpoint is a folder ({', '.join(FILES)})")
    if not folder.is_dir():
        raise UsageError(f"checkpoint '{folder}' not found")
    config = read_config(folder, kind, name)
    tensors = read_weights(folder)
    module = build(config)
    load_strict(module, tensors, where=f"checkpoint '{folder}'")
    return module.eval(), config


def _is_torch_file(path: Path) -> bool:
    try:
        torch_file_format(path)
        return True
    except UsageError:
        return False


def peek_folder(folder: str | os.PathLike, kind: str | None = None, name: str | None = None) -> str:
    """One line on a checkpoint folder from config.json and the safetensors header alone."""
    folder = Path(folder)
    if not folder.is_dir():
        what = "a file" if folder.is_file() else "not found"
        raise UsageError(f"'{folder}' is {what}; a prior checkpoint is a folder ({', '.join(FILES)})")
    config = read_config(folder, kind, name)
    path = folder / WEIGHTS_NAME
    if not path.is_file():
        raise UsageError(f"'{folder}' has no {WEIGHTS_NAME}")
    try:  # safetensors: 8-byte little-endian header length, then a JSON header
        with open(path, "rb") as f:
            size = int.from_bytes(f.read(8), "little")
            if not 0 < size <= min(path.stat().st_size - 8, 100_000_000):
                raise ValueError(f"header length {size}")
            header = json.loads(f.read(size))
        shapes = [v["shape"] for k, v in header.items() if k != "__metadata__"]
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
        raise UsageError(f"'{path}' is not a safetensors file ({e})") from None
    params = sum(math.prod(shape) for shape in shapes)
    return (f"{config['kind']}={config['name']} checkpoint, {len(shapes)} tensors ({params:,} values), "
            f"tasks {', '.join(config['tasks'])}")  # fmt: skip


def read_weights(folder: Path) -> dict[str, torch.Tensor]:
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(folder) / WEIGHTS_NAME
    if not path.is_file():
        _refuse_pickles(folder)
        raise UsageError(f"'{folder}' has no {WEIGHTS_NAME}")
    if _is_torch_file(path):
        raise UsageError(f"'{path}' is a pickle, not safetensors; priorzoo never unpickles weights")
    try:
        return load_file(str(path), device="cpu")
    except (SafetensorError, OSError, ValueError) as e:
        raise UsageError(f"'{path}' is not a valid safetensors file: {str(e).splitlines()[0]}") from None


def _refuse_pickles(folder: Path) -> None:
    pickles = sorted(p.name for p in Path(folder).iterdir() if p.is_file() and p.suffix in PICKLE_SUFFIXES)
    if pickles:
        raise UsageError(f"'{folder}' holds pickled weights ({', '.join(pickles)}); priorzoo uses {WEIGHTS_NAME} only")




# ---- the folder as uploaded -------------------------------------------------------------------
def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_entries(folder: Path, names: list[str] | tuple[str, ...]) -> list[tuple[str, int, str]]:
    """(name, bytes, sha256) of each file, in order: exactly what an upload of them holds."""
    return [(f, (folder / f).stat().st_size, sha256(folder / f)) for f in names]


def validate_folder(folder: str | os.PathLike) -> tuple[dict, list[tuple[str, int, str]]]:
    """Check a folder is a complete checkpoint; (config, [(file, size, sha256)] in FILES order).

    Checks: config valid, weights are a non-empty safetensors file, a card
    with parsable YAML metadata naming `library_name: priorzoo`. Other files are not looked at.
    """
    folder = existing_dir(Path(folder), "checkpoint folder")
    config = read_config(folder)
    missing = [f for f in FILES if not (folder / f).is_file()]
    if missing:
        raise UsageError(f"'{folder}' is incomplete: no {', '.join(missing)} (save it with save_prior_checkpoint)")
    tensors = read_weights(folder)
    if not tensors:
        raise UsageError(f"'{folder / WEIGHTS_NAME}' holds no tensors")
    check_card(folder / CARD_NAME)
    return config, file_entries(folder, FILES)


def check_card(path: Path) -> None:
    from huggingface_hub import ModelCard

    try:
        card = ModelCard.load(path)
    except Exception as e:  # its YAML errors are ValueError, yaml.YAMLError, ...
        raise UsageError(f"model card '{path}' does not parse: {str(e).splitlines()[0]}") from None
    if card.data.to_dict().get("library_name") != "priorzoo":
        raise UsageError(f"model card '{path}' has no 'library_name: priorzoo' in its YAML metadata")


# ---- model cards ------------------------------------------------------------------------------
def card_tags(config: dict) -> list[str]:
    kind = config["kind"]
    return ["reinforcement-learning", "robotics", "metaworld", "priorzoo", kind if kind == COMPONENT else f"{kind}-prior"]


def card_data(config: dict):
    """The card's YAML metadata as a huggingface_hub ModelCardData."""
    from huggingface_hub import EvalResult, ModelCardData

    model_name = config.get("hub_repo") or f"priorzoo-{config['kind']}-{config['name']}"
    results = [
        EvalResult(task_type="reinforcement-learning", task_name=f"{config['kind']} prior quality",
                   dataset_type="metaworld", dataset_name="Meta-World MT1: " + ", ".join(config["tasks"]),
                   metric_type=metric, metric_name=metric, metric_value=value)
        for metric, value in sorted(config["metrics"].items())
    ] + [
        EvalResult(task_type="reinforcement-learning", task_name=f"{config['kind']} prior quality",
                   dataset_type=f"metaworld/{task}", dataset_name=f"Meta-World MT1 {task}",
                   metric_type=metric, metric_name=metric, metric_value=value)
        for task, metrics in sorted(config.get("task_metrics", {}).items())
        for metric, value in sorted(metrics.items())
    ]  # fmt: skip
    return ModelCardData(
        library_name="priorzoo",
        license=config.get("license", DEFAULT_LICENSE),
        tags=card_tags(config),
        pipeline_tag="reinforcement-learning",
        model_name=model_name,
        eval_results=results or None,
        metaworld_tasks=list(config["tasks"]),
        prior_kind=config["kind"],
        prior_name=config["name"],
    )


def render_card(config: dict) -> str:
    """The model card of a checkpoint config: deterministic, so it can be checked against it."""
    config = validate_config(config)
    kind, name, tasks = config["kind"], config["name"], config["tasks"]
    repo = config.get("hub_repo") or "ORG/NAME"
    task = tasks[0]
    lines = [
        "---",
        card_data(config).to_yaml().rstrip("\n"),
        "---",
        "",
        f"# priorzoo {kind}{'' if kind == COMPONENT else ' prior'} `{name}`" + (f" ({repo})" if config.get("hub_repo") else ""),
        "",
        f"A {KIND_WORDS[kind]} for priorzoo (Foundation RL on Meta-World): "
        f"given an observation of task T it returns {KIND_OUTPUT[kind]}. The Foundation Actor-Critic "
        f"(FAC) learns from its policy, value and success priors alone, with no environment reward.",
        "",
    ]
    if config.get("description"):
        lines += [config["description"].strip(), ""]
    lines += [
        f"- provider: `{kind}={name}` (the priorzoo registry rebuilds the network from `config.json`)",
        f"- tasks: {', '.join(tasks)}",
        f"- license: {config.get('license', DEFAULT_LICENSE)}",
        "",
        "## Architecture",
        "",
        "| hyperparameter | value |",
        "|---|---|",
        *[f"| {k} | `{json.dumps(v, sort_keys=True)}` |" for k, v in sorted(config["arch"].items())],
        "",
        "## Training",
        "",
        "Produced by exactly this command:",
        "",
        "```bash",
        config["train_command"].strip(),
        "```",
        "",
        "## Quality",
        "",
    ]
    rows = [(", ".join(tasks), m, v) for m, v in sorted(config["metrics"].items())] + [
        (t, m, v) for t, ms in sorted(config.get("task_metrics", {}).items()) for m, v in sorted(ms.items())
    ]
    if rows:
        lines += ["| tasks | metric | value |", "|---|---|---|", *[f"| {t} | {m} | {v:g} |" for t, m, v in rows]]
    else:
        lines += ["Not measured yet."]
    lines += ["", "Measured by `priorzoo` (see `priorzoo/priors/quality.py` for what each metric means).", ""]
    if kind != COMPONENT:  # a component is used by the distill pipelines, never named in a spec
        lines += usage_lines(kind, name, repo, task)
    lines += [
        "## Files",
        "",
        f"- `{CONFIG_NAME}`: kind, provider, architecture, tasks, training command, metrics",
        f"- `{WEIGHTS_NAME}`: the network's state_dict",
        "",
    ]
    return "\n".join(lines)


def card_with_section(card: str, section: str) -> str:
    """The card with `section` (Markdown from its own `## ` heading) before its Usage section, or
    at its end when it has none."""
    marker = "\n## Usage\n"
    head, found, tail = card.partition(marker)
    if not found:
        return card.rstrip("\n") + "\n\n" + section.strip("\n") + "\n"
    return head.rstrip("\n") + "\n\n" + section.strip("\n") + "\n" + marker + tail


def usage_lines(kind: str, name: str, repo: str, task: str) -> list[str]:
    return [
        "## Usage",
        "",
        "```bash",
        f"priorzoo bench --prior {kind}={name}@hf:{repo}@REV",
        f"priorzoo train --task {task} --prior {kind}={name}@hf:{repo}@REV",
        "```",
        "",
        "```python",
        "from priorzoo.priors import build_prior",
        "from priorzoo.tasks import get_task",
        "",
        f'prior = build_prior("{kind}={name}@hf:{repo}@REV", get_task("{task}"), seed=1)',
        "```",
        "",
        "REV is a tag, branch or commit sha (omit `@REV` for `main`); pin a tag or a sha for "
        "reproducible runs. Weights load with safetensors and strict key matching.",
        "",
    ]


# ---- shipped checkpoints and their cards ------------------------------------------------------
def find_checkpoints(root: str | os.PathLike) -> dict[str, Path]:
    """Every checkpoint folder under `root` (any depth), by folder name (names must be unique)."""
    root = Path(root)
    if not root.is_dir():
        return {}
    found: dict[str, Path] = {}
    for cfg in sorted(root.rglob(CONFIG_NAME)):
        try:
            is_ours = json.loads(cfg.read_text()).get("format") == FORMAT
        except (UnicodeDecodeError, json.JSONDecodeError, AttributeError):
            is_ours = False
        if not is_ours:
            continue
        name = cfg.parent.name
        if name in found:
            raise UsageError(f"two checkpoints named '{name}': {found[name]} and {cfg.parent}")
        found[name] = cfg.parent
    return found


def check_cards(checkpoints_root: str | os.PathLike, cards_dir: str | os.PathLike) -> list[str]:
    """What is out of date: one line per problem (empty when every card matches its config).

    For each checkpoint folder NAME under checkpoints_root, both `cards_dir/NAME.md` and the
    folder's own README.md must equal `render_card(config)`.
    """
    problems = []
    cards_dir = Path(cards_dir)
    for name, folder in find_checkpoints(checkpoints_root).items():
        want = render_card(read_config(folder))
        for path in (cards_dir / f"{name}.md", folder / CARD_NAME):
            if not path.is_file():
                problems.append(f"{path}: missing (card of {folder})")
            elif path.read_text() != want:
                problems.append(f"{path}: out of date with {folder / CONFIG_NAME}")
    return problems


def sync_cards(checkpoints_root: str | os.PathLike, cards_dir: str | os.PathLike) -> list[Path]:
    """Regenerate `cards_dir/NAME.md` and each folder's README.md; returns the files rewritten."""
    cards_dir = Path(cards_dir)
    written = []
    for name, folder in find_checkpoints(checkpoints_root).items():
        text = render_card(read_config(folder))
        for path in (cards_dir / f"{name}.md", folder / CARD_NAME):
            if not path.is_file() or path.read_text() != text:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(text)
                written.append(path)
    return written
