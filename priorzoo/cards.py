"""The model card of a checkpoint folder (its README.md): YAML metadata the Hub reads (library,
tags, license, tasks, model-index eval results), then what the prior is, how it was made and how
to use it. Rendered from config.json alone, so `priorzoo cards --check` can tell a stale card.
`save_prior_checkpoint` writes a whole folder, its card rendered here (the folder's format and
loading are priorzoo.checkpoint, below).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from torch import nn

from priorzoo.checkpoint import (
    CARD_NAME,
    COMPONENT,
    CONFIG_NAME,
    FORMAT,
    FORMAT_VERSION,
    WEIGHTS_NAME,
    config_text,
    find_checkpoints,
    read_config,
    validate_config,
)
from priorzoo.errors import UsageError
from priorzoo.files import atomic_write, save_tensors

CARDS_DIR = Path("model_cards")  # where a checkout keeps a copy of each shipped card, <name>.md
DEFAULT_LICENSE = "mit"
KIND_WORDS = {"policy": "policy prior M_pi(s|T)", "value": "value prior M_V(s|T)",
              "success": "success-reward prior M_R(s|T)", COMPONENT: "building block of priors"}  # fmt: skip
KIND_OUTPUT = {"policy": "an action in [-1, 1]^4", "value": "a scalar value",
               "success": "a 0/1 success flag", COMPONENT: "what its description says"}  # fmt: skip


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
                atomic_write(path, text)
                written.append(path)
    return written


# ---- a checkpoint folder with its card --------------------------------------------------------
def save_prior_checkpoint(folder: str | os.PathLike, module: nn.Module, config: dict, card: str | None = None) -> Path:
    """Write config.json, model.safetensors and README.md (card, default `render_card(config)`).

    `format`/`format_version` are filled in; the config is validated first. Returns the folder.
    Other files already in the folder are left alone: they are not part of the checkpoint, never
    loaded and never uploaded.
    """
    config = validate_config({"format": FORMAT, "format_version": FORMAT_VERSION, **config})
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in module.state_dict().items()}
    if not tensors:
        raise UsageError("the module has no parameters or buffers to save")
    # one metadata key only: safetensors writes metadata in hash-map order, so several keys would
    # make the bytes (and the published sha256) differ between two saves of the same weights
    save_tensors(folder / WEIGHTS_NAME, tensors, metadata={"format": "pt"})
    atomic_write(folder / CONFIG_NAME, config_text(config))
    atomic_write(folder / CARD_NAME, render_card(config) if card is None else card)
    return folder
