"""The `priorzoo` command line. User mistakes print one line and exit with code 2."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from priorzoo.errors import UsageError

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False, no_args_is_help=True,
                  help="Foundation RL: prior zoo, FAC training and benchmarks on Meta-World.")  # fmt: skip
priors_app = typer.Typer(no_args_is_help=True, help="List, inspect and evaluate priors.")
app.add_typer(priors_app, name="priors")

PriorOpt = Annotated[Optional[list[str]], typer.Option("--prior", "-p", help="KIND=SPEC, repeatable (see README)")]


@app.command()
def tasks(all: Annotated[bool, typer.Option("--all", help="every Meta-World MT1 task, not just the paper's")] = False) -> None:
    """List the task suite: name, Meta-World id, horizon (frames), camera."""
    from priorzoo.tasks import list_tasks

    for t in list_tasks(paper_only=not all):
        print(f"{t.name:<28} {t.env_id:<32} horizon {t.horizon:<4} camera {t.camera}{'  (paper)' if t.paper and all else ''}")


@app.command()
def train(
    task: Annotated[str, typer.Option(help="task name, e.g. drawer-open (see `priorzoo tasks`)")] = "drawer-open",
    obs: Annotated[str, typer.Option(help="what the agent sees: state or pixels")] = "pixels",
    method: Annotated[str, typer.Option(help="fac, drqv2 (dense reward) or drqv2-success (0/1 reward)")] = "fac",
    prior: PriorOpt = None,
    frames: Annotated[int, typer.Option(help="environment frames to train for")] = 1_000_000,
    seed: Annotated[int, typer.Option()] = 1,
    out: Annotated[Optional[Path], typer.Option(help="run directory (resumed if it exists)")] = None,
    alpha: Annotated[Optional[float], typer.Option(help="weight of the success prior (paper: 100)")] = None,
    beta: Annotated[Optional[float], typer.Option(help="weight of the policy-prior term (paper: 1)")] = None,
    eval_every: Annotated[int, typer.Option(help="frames between evaluations")] = 10_000,
    eval_episodes: Annotated[int, typer.Option()] = 20,
    layout: Annotated[str, typer.Option(help="random (new layout per episode) or fixed")] = "random",
    bf16: Annotated[bool, typer.Option(help="bf16 autocast + channels_last for the pixel encoder")] = False,
    device: Annotated[str, typer.Option(help="auto, cpu, cuda, cuda:1, ...")] = "auto",
    threads: Annotated[int, typer.Option(help="torch threads (0: torch's default)")] = 0,
) -> None:
    """Train FAC or a baseline on one task; resumes if --out holds a run with the same config."""
    import torch

    from priorzoo.config import make_config
    from priorzoo.tasks import get_task
    from priorzoo.train import train as run

    get_task(task)
    cfg = make_config(task, obs=obs, method=method, priors=tuple(prior or ()), alpha=alpha, beta=beta,
                      frames=frames, seed=seed, eval_every_frames=eval_every, checkpoint_every_frames=eval_every,
                      eval_episodes=eval_episodes, layout=layout, bf16=bf16, device=device)  # fmt: skip
    if threads:
        torch.set_num_threads(threads)
    out = out or Path("runs") / f"{task}-{method}-{obs}-s{seed}"
    rows = run(cfg, out)
    last = rows[-1]
    print(f"done: {out}  frame {last['frame']}  success {last['success_rate']:.0%}  (eval.csv has {len(rows)} evaluations)")


@priors_app.command("list")
def priors_list() -> None:
    """Every registered prior provider: kind, name, parameters, needs, description."""
    from priorzoo.priors import list_priors

    print(f"{'kind':<8} {'spec':<24} {'needs':<22} description")
    for kind in ("policy", "value", "success"):
        print(f"{kind:<8} {'none':<24} {'-':<22} switched off (the paper's ablation)")
        for p in list_priors(kind):
            sig = p.signature() + (":POLICY" if p.wraps else "") + ("@PATH" if p.checkpoint else "")
            print(f"{kind:<8} {sig:<24} {p.requirements():<22} {p.description}")


@priors_app.command("show")
def priors_show(spec: Annotated[str, typer.Argument(help="KIND=SPEC")]) -> None:
    """The resolved configuration of one spec."""
    from priorzoo.priors.registry import base_spec, get_provider, needs_of, resolve_params, validate
    from priorzoo.priors.spec import parse_spec

    s = parse_spec(spec)
    validate(s)
    print(f"spec      {s}")
    if s.name == "none":
        print("          switched off")
        return
    p = get_provider(s)
    for param, value in zip(p.params, resolve_params(s, p)):
        print(f"{param.name:<9} {value:g}{param.unit}")
    if p.wraps:
        print(f"base      {base_spec(s)}")
    if s.source:
        print(f"source    {s.source}")
    print(f"needs     {', '.join(sorted(needs_of(s))) or '-'}")
    print(f"about     {p.description}")


def main() -> None:
    try:
        app(standalone_mode=False)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("interrupted; progress up to the last checkpoint is kept", file=sys.stderr)
        sys.exit(130)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except Exception as e:  # click's own usage errors
        import click

        if isinstance(e, click.ClickException):
            e.show()
            sys.exit(e.exit_code)
        if isinstance(e, click.exceptions.Abort):
            sys.exit(130)
        raise


if __name__ == "__main__":
    main()
