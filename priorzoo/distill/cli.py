"""`priorzoo distill {data,idm,opening,policy,success,vip,progress,report}`: train the learned priors.

Registered in priorzoo/cli.py with
`from priorzoo.distill.cli import app as distill_app; app.add_typer(distill_app, name="distill")`;
`python -m priorzoo.distill.cli ...` runs the same commands on its own.

Every training command resumes from its `--work` folder (default runs/distill/<out's name>),
writes a checkpoint folder to `--out` whose config records the exact command (every option
spelled out) that re-creates it, and, for priors, measures it with `evaluate_prior`.
Options left out take the pipeline's defaults (Table 1 of the paper where it gives them).
The training commands are made from their settings (priorzoo.distill.settings): an option
per field, its help and range from the field's metadata.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Optional, Union

import typer

from priorzoo.checks import NON_NEGATIVE, SEED
from priorzoo.distill.settings import (
    IDMInvocation,
    IDMSettings,
    Invocation,
    OpeningSettings,
    PolicySettings,
    ProgressSettings,
    SuccessSettings,
    VIPSettings,
    option_of,
)
from priorzoo.interrupts import resumable
from priorzoo.paths import SHIPPED_IN_CHECKOUT

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  help="Train learned priors from rendered rollouts and videos.")


def _parameter(f: dataclasses.Field, hint: Any) -> inspect.Parameter:
    """The typer option of a settings field: --NAME (a bool: --NAME/--no-NAME), with the help and
    check of the field's `option`. Its default is None (left out: the field's own default applies),
    or the one the option shows; a bool's is the field's."""
    opt = option_of(f)
    if hint is bool:
        decl = opt.flag or f"--{f.name.replace('_', '-')}/--no-{f.name.replace('_', '-')}"
        annotation, default = Annotated[bool, typer.Option(decl, help=opt.help)], f.default
    else:
        value = str if opt.parse else _without_none(hint)
        annotation = Annotated[Optional[value], typer.Option(help=opt.help, callback=opt.check)]
        default = opt.default
    return inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=annotation)


def _without_none(hint: Any) -> Any:
    if typing.get_origin(hint) in (Union, types.UnionType):
        return next(a for a in typing.get_args(hint) if a is not type(None))
    return hint


def _inputs_first(cls: type) -> list[dataclasses.Field]:
    """The fields of settings `cls`, those without a default (what it trains on) leading."""
    fields = dataclasses.fields(cls)
    return sorted(fields, key=lambda f: f.default is not dataclasses.MISSING)


def training_command(name: str, settings: type, invocation: type, pipeline: str, doc: str) -> None:
    """Register `priorzoo distill NAME`: an option per field of `settings` and of `invocation`;
    it calls `pipeline` ("module:function", imported only then: the CLI starts without torch) with
    the settings made of the options given (the others keep the fields' defaults)."""
    fields = [*_inputs_first(settings), *dataclasses.fields(invocation)]
    hints = {**typing.get_type_hints(settings), **typing.get_type_hints(invocation)}

    def command(**options: Any) -> None:
        given = {f.name: option_of(f).parse(options[f.name]) if option_of(f).parse else options[f.name]
                 for f in fields if options[f.name] is not None}  # fmt: skip
        run = invocation(**{f.name: given[f.name] for f in dataclasses.fields(invocation) if f.name in given})
        chosen = settings(**{f.name: given[f.name] for f in dataclasses.fields(settings) if f.name in given})
        module, _, function = pipeline.partition(":")
        train = getattr(importlib.import_module(module), function)
        import torch

        torch.set_num_threads(run.threads)
        path = train(chosen, **{k: v for k, v in dataclasses.asdict(run).items() if k != "threads"})
        if path is not None:
            print(f"checkpoint: {path}")

    command.__signature__ = inspect.Signature([_parameter(f, hints[f.name]) for f in fields])
    command.__doc__ = doc
    app.command(name)(resumable(command))


@app.command()
@resumable
def data(
    out: Annotated[Path, typer.Option(help="data directory (resumed if it exists)")] = Path("runs/distill/data"),
    tasks: Annotated[Optional[str], typer.Option(help="comma-separated tasks (default: the paper's 8)")] = None,
    noisy: Annotated[int, typer.Option(help="noisy-expert episodes per task", callback=NON_NEGATIVE)] = 12,
    random: Annotated[int, typer.Option(help="random-action episodes per task", callback=NON_NEGATIVE)] = 6,
    noise: Annotated[float, typer.Option(help="std of the Gaussian noise on the expert's actions", callback=NON_NEGATIVE)] = 0.3,
    seed: Annotated[int, typer.Option(help="layouts and noise", callback=SEED)] = 0,
) -> None:
    """Render noisy-expert and random-action episodes of each task as .npz (frames, states, actions, success)."""
    from priorzoo.distill.data import DataSettings, render_dataset
    from priorzoo.tasks import PAPER_TASKS, get_task

    names = tuple(get_task(t.strip()).name for t in tasks.split(",")) if tasks else tuple(PAPER_TASKS)
    path = render_dataset(DataSettings(out=out, tasks=names, noisy=noisy, random=random, noise=noise, seed=seed))
    print(f"data: {path}")


training_command("idm", IDMSettings, IDMInvocation, "priorzoo.distill.idm:run_idm",
                 "Train the inverse dynamics model rho(o_t, o_{t+1}) -> a_t (Table 1: lr 1e-4, 50 epochs), or on a window.")
training_command("opening", OpeningSettings, Invocation, "priorzoo.distill.opening:run_opening",
                 "Train the finger-opening reader: the gripper labels of `distill policy --opening`, read from frames.")
training_command("policy", PolicySettings, Invocation, "priorzoo.distill.policy:run_policy",
                 "Distil the policy prior: IDM pseudo-actions on videos, then frame + task one-hot -> action.\n\n"
                 "Table 1: lr 5e-4, 300 epochs.")  # fmt: skip
training_command("success", SuccessSettings, Invocation, "priorzoo.distill.success:run_success",
                 "Train the success classifier on frames labelled by ground-truth success; threshold from held-out "
                 "episodes.")  # fmt: skip
training_command("vip", VIPSettings, Invocation, "priorzoo.distill.indomain_vip:run_vip",
                 "Train an in-domain VIP encoder on task videos (the VIP objective, a small CPU-sized backbone).")
training_command("progress", ProgressSettings, Invocation, "priorzoo.distill.progress:run_progress",
                 "Train a progress value on task videos: the goal-embedding distance regresses the fraction left.")


@app.command()
def report(
    checkpoints: Annotated[Path, typer.Option(help="root of the shipped checkpoints")] = SHIPPED_IN_CHECKOUT,
    csv: Annotated[Path, typer.Option(help="the quality CSV the pipelines filled (--report-csv)")] = Path(
        "reports/learned_priors/quality.csv"),
    out: Annotated[Path, typer.Option(help="Markdown report to write")] = Path("reports/learned_priors/quality.md"),
) -> None:  # fmt: skip
    """Write the quality report of the learned checkpoints (commands, data, measured quality)."""
    from priorzoo.checks import writable_file
    from priorzoo.distill.report import write_quality_report

    print(f"report: {write_quality_report(checkpoints, csv, writable_file(out, 'quality report'))}")


if __name__ == "__main__":
    from priorzoo.cli import main

    main(app)
