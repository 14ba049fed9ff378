"""The `priorzoo` command line. User mistakes print one line and exit with code 2."""

from __future__ import annotations

import errno
import functools
import inspect
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from priorzoo.checks import NON_NEGATIVE, POSITIVE, SEED, SEED_MAX
from priorzoo.errors import UsageError
from priorzoo.interrupts import Resumable, resumable

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False, no_args_is_help=True,
                  help="Foundation RL: prior zoo, FAC training and benchmarks on Meta-World.")  # fmt: skip
priors_app = typer.Typer(no_args_is_help=True, help="List, inspect and evaluate priors.")
app.add_typer(priors_app, name="priors")

PriorOpt = Annotated[Optional[list[str]], typer.Option("--prior", "-p", help="KIND=SPEC, repeatable (see README)")]


def _loggers(value: Optional[list[str]]) -> list[str]:
    from priorzoo.tracking.loggers import check_loggers

    return list(check_loggers(value or ()))


LoggerOpt = Annotated[Optional[list[str]], typer.Option(
    "--logger", callback=_loggers, help="csv (always written), tensorboard (RUN/tb/) or wandb (RUN/wandb/; "
    "WANDB_MODE=offline works with no network); repeatable; tensorboard and wandb need their extras")]  # fmt: skip
VIDEO_HELP = "film the first episode of every N-th evaluation, and of the last, as RUN/videos/frame_<F>.mp4; 0: none"

# the options of every command that runs a suite on the harness (bench, tune): declared once
DeviceOpt = Annotated[str, typer.Option(help="auto (every GPU torch sees, one per worker in turn; else the CPU), "
                                             "cpu, cuda, cuda:1, ...")]  # fmt: skip
WorkersOpt = Annotated[int, typer.Option(help="parallel workers (at most one per group of runs to train)",
                                         callback=POSITIVE)]  # fmt: skip
GroupOpt = Annotated[Optional[int], typer.Option(metavar="N", callback=POSITIVE,
                                                 help="train up to N seeds of one configuration side by side in one "
                                                      "worker: the same results as alone, up to float rounding "
                                                      "(default: 3 without a GPU, else 1)")]  # fmt: skip
ExecutorOpt = Annotated[str, typer.Option(help="local (process pool), ray, or slurm (one job array, submitit)")]
AddressOpt = Annotated[Optional[str], typer.Option(help="Ray cluster address (default: a local Ray)")]
SlurmClusterOpt = Annotated[str, typer.Option(help="slurm (sbatch), or local: submitit runs the same job array as "
                                                   "processes on this machine")]  # fmt: skip
SlurmPartitionOpt = Annotated[Optional[str], typer.Option(help="SLURM partition (default: the cluster's)")]
SlurmTimeOpt = Annotated[int, typer.Option(metavar="MINUTES", callback=POSITIVE,
                                           help="time limit per array task; a task stopped by it (or preempted) "
                                                "is requeued and resumes from its runs' checkpoints")]  # fmt: skip
SlurmCpusOpt = Annotated[int, typer.Option(help="CPUs per array task (its torch threads)", callback=POSITIVE)]
SlurmGpusOpt = Annotated[int, typer.Option(help="GPUs per array task", callback=NON_NEGATIVE)]
SlurmSbatchOpt = Annotated[Optional[list[str]], typer.Option(metavar="KEY=VALUE",
                                                             help="another sbatch flag, e.g. account=rl (repeatable)")]
DryRunOpt = Annotated[bool, typer.Option("--dry-run", help="list the runs, each as --out holds it (finished, resumes at a frame, new), and exit")]
DropReplayOpt = Annotated[bool, typer.Option("--drop-replay",
                                             help="delete each run's replay/ once it has finished (~0.5 GB a "
                                                  "100k-frame state run; results and checkpoint stay): it can "
                                                  "then not continue to more frames or calibrate an oracle value")]


@app.command()
def tasks(all: Annotated[bool, typer.Option("--all", help="every Meta-World MT1 task, not just the paper's")] = False) -> None:
    """List the task suite: name, Meta-World id, horizon (frames), camera."""
    from priorzoo.tasks import list_tasks

    for t in list_tasks(paper_only=not all):
        print(f"{t.name:<28} {t.env_id:<32} horizon {t.horizon:<4} camera {t.camera}{'  (paper)' if t.paper and all else ''}")


@app.command()
@resumable
def train(
    task: Annotated[str, typer.Option(help="task name, e.g. drawer-open (see `priorzoo tasks`)")] = "drawer-open",
    obs: Annotated[str, typer.Option(help="what the agent sees: state or pixels")] = "pixels",
    method: Annotated[str, typer.Option(help="fac (the paper's), drqv2 (dense reward), drqv2-success (0/1 reward), sac-fac; `priorzoo methods` lists them")] = "fac",
    prior: PriorOpt = None,
    frames: Annotated[int, typer.Option(help="environment frames to train for", callback=POSITIVE)] = 1_000_000,
    seed: Annotated[int, typer.Option(help=f"0 to {SEED_MAX}", callback=SEED)] = 1,
    out: Annotated[Optional[Path], typer.Option(help="run directory (resumed if it exists)")] = None,
    alpha: Annotated[Optional[float], typer.Option(help="weight of the success prior (paper: 100)", callback=NON_NEGATIVE)] = None,
    beta: Annotated[Optional[float], typer.Option(help="weight of the policy-prior term (paper: 1)", callback=NON_NEGATIVE)] = None,
    preset: Annotated[Optional[str], typer.Option(help="FAC's settings: paper (the seed paper's FAC; default for pixels) or cpu (default for state)")] = None,
    eval_every: Annotated[int, typer.Option(help="frames between evaluations", callback=POSITIVE)] = 10_000,
    eval_episodes: Annotated[int, typer.Option(callback=POSITIVE)] = 20,
    layout: Annotated[str, typer.Option(help="random (new layout per episode) or fixed")] = "random",
    bf16: Annotated[bool, typer.Option(help="bf16 matmuls and convolutions on bf16 copies of the weights")] = False,
    device: Annotated[str, typer.Option(help="auto, cpu, cuda, cuda:1, ...")] = "auto",
    threads: Annotated[int, typer.Option(help="torch threads (0: torch's default)", callback=NON_NEGATIVE)] = 0,
    set_: Annotated[Optional[list[str]], typer.Option("--set", help="KEY=VALUE for other hyperparameters, e.g. lr=3e-4 (repeatable)")] = None,
    logger: LoggerOpt = None,
    video_every: Annotated[int, typer.Option(metavar="N", help=VIDEO_HELP, callback=NON_NEGATIVE)] = 1,
) -> None:
    """Train FAC or a baseline on one task; resumes if --out holds a run with the same config."""
    import torch

    from priorzoo.config import make_config, parse_settings
    from priorzoo.tasks import get_task
    from priorzoo.tracking.loggers import Tracking
    from priorzoo.trainer import train as run

    get_task(task)
    settings = parse_settings(set_ or [], method)
    if bf16:  # an agent setting: only agents that have it accept it
        settings["bf16"] = True
    cfg = make_config(task, obs=obs, method=method, priors=tuple(prior or ()), alpha=alpha, beta=beta, preset=preset,
                      frames=frames, seed=seed, eval_every_frames=eval_every, checkpoint_every_frames=eval_every,
                      eval_episodes=eval_episodes, layout=layout, device=device, video_every=video_every,
                      **settings)  # fmt: skip
    if threads:
        torch.set_num_threads(threads)
    out = out or Path("runs") / f"{task}-{method}-{obs}-s{seed}"
    rows = run(cfg, out, tracking=Tracking(tuple(logger or ())))
    last = rows[-1]
    print(f"done: {out}  frame {last['frame']}  success {last['success_rate']:.0%}  (eval.csv has {len(rows)} evaluations)")
    if "tensorboard" in (logger or ()):
        print(f"curves: tensorboard --logdir {out}")


@app.command()
def methods() -> None:
    """Every registered method: its agent, default priors, reward and presets."""
    from priorzoo.methods import METHODS

    print(f"{'method':<14} {'agent':<6} {'reward':<22} {'presets (default)':<36} about")
    for m in METHODS.values():
        reward = "dense (Meta-World)" if m.reward.source == "dense" else f"priors, alpha {m.reward.alpha:g}"
        presets = ", ".join(p + "".join(f" ({o})" for o, d in m.default_preset.items() if d == p) for p in m.presets)
        print(f"{m.name:<14} {m.agent:<6} {reward:<22} {presets or '-':<36} {m.help}")


@priors_app.command("list")
def priors_list() -> None:
    """Every registered prior provider: kind, name, parameters, needs, distribution, description."""
    from priorzoo.priors import list_priors

    print(f"{'kind':<8} {'spec':<24} {'needs':<28} {'from':<10} description")
    for kind in ("policy", "value", "success"):
        print(f"{kind:<8} {'none':<24} {'-':<28} {'priorzoo':<10} switched off (the paper's ablation)")
        for p in list_priors(kind):
            sig = p.signature() + (":POLICY" if p.wraps else "") + ("[@PATH]" if p.shipped else "@PATH" if p.checkpoint else "")
            print(f"{kind:<8} {sig:<24} {p.requirements():<28} {p.distribution:<10} {p.description}")


@priors_app.command("show")
def priors_show(spec: Annotated[str, typer.Argument(help="KIND=SPEC")]) -> None:
    """The resolved configuration of one spec."""
    from priorzoo.priors.registry import base_spec, get_provider, needs_of, resolve_params, source_of, validate
    from priorzoo.priors.spec import parse_spec

    s = parse_spec(spec)
    validate(s)
    if s.name == "none":
        print(f"spec      {s}\n          switched off")
        return
    p = get_provider(s)
    lines = [f"spec      {s}"]
    lines += [f"{param.name:<9} {value:g}{param.unit}" for param, value in zip(p.params, resolve_params(s, p))]
    if p.wraps:
        lines.append(f"base      {base_spec(s)}")
    if p.checkpoint:
        path = source_of(s, p)
        lines.append(f"source    {s.source or f'{path} (shipped)'}")
        lines.append(f"holds     {p.peek(path)}")  # its header only; not a checkpoint: UsageError
    lines.append(f"needs     {', '.join(sorted(needs_of(s))) or '-'}")
    lines.append(f"about     {p.description}")
    print("\n".join(lines))


@priors_app.command("eval")
@resumable
def priors_eval(
    spec: Annotated[list[str], typer.Argument(help="one or more KIND=SPEC")],
    task: Annotated[list[str], typer.Option("--task", "-t", help="task (repeatable); default: the paper's 8")] = None,
    episodes: Annotated[int, typer.Option(help="episodes per measurement", callback=POSITIVE)] = 20,
    seed: Annotated[int, typer.Option(help=f"0 to {SEED_MAX}", callback=SEED)] = 0,
    out: Annotated[Optional[Path], typer.Option(help="CSV to write (resumes rows already there)")] = None,
    video: Annotated[Optional[Path], typer.Option(metavar="DIR", help="save each policy prior acting alone (its "
                     "measured episode 0) as DIR/<task>-<spec>.mp4; other kinds are not filmed")] = None,
) -> None:
    """Measure priors on their own: success alone, value-progress correlation, FP/FN rates."""
    from priorzoo.checks import writable_dir, writable_file
    from priorzoo.priors.filming import save_policy_videos
    from priorzoo.priors.quality import markdown, quality_table
    from priorzoo.tasks import PAPER_TASKS

    if out is not None:
        writable_file(out, "quality CSV")
    if video is not None:
        writable_dir(video, "video directory")
    tasks = task or list(PAPER_TASKS)
    table = quality_table(spec, tasks, episodes, seed, csv=out)
    print(markdown(table))
    if out:
        print(f"written: {out}")
    if video is not None:
        for path, solved in save_policy_videos(spec, tasks, seed, video):
            print(f"video: {path}  ({'solved' if solved else 'not solved'})")


@priors_app.command("profile")
def priors_profile(
    spec: Annotated[str, typer.Argument(help="a value prior, value=SPEC")],
    task: Annotated[str, typer.Option("--task", "-t", help="task name")],
    episodes: Annotated[int, typer.Option(help="scripted-expert episodes", callback=POSITIVE)] = 20,
    seed: Annotated[int, typer.Option(help=f"0 to {SEED_MAX}", callback=SEED)] = 0,
    points: Annotated[int, typer.Option(help="fractions of the way from reset to success, 2 or more")] = 11,
    out: Annotated[Optional[Path], typer.Option(help="CSV to write")] = None,
) -> None:
    """A value prior along the value meter's expert episodes: one row per episode, its value at
    evenly spaced fractions of the way from reset (0) to the first success (1), and the mean."""
    from priorzoo.checks import writable_file
    from priorzoo.priors.quality import value_profile

    if out is not None:
        writable_file(out, "profile CSV")
    table = value_profile(spec, task, episodes, seed, points)
    if table.empty:
        print(f"no expert episode of {episodes} succeeded at step 2 or later: nothing to profile")
        return
    print(table.to_markdown(index=False, floatfmt=["g", "g", *[".2f"] * (table.shape[1] - 2)]))
    print("mean: " + "  ".join(f"{k} {v:.2f}" for k, v in table.drop(columns=["episode", "steps"]).mean().items()))
    if out is not None:
        table.to_csv(out, index=False)
        print(f"written: {out}")


HARNESS = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=annotation)
           for name, annotation, default in (
               ("device", DeviceOpt, "auto"), ("workers", WorkersOpt, 2), ("group", GroupOpt, None),
               ("executor", ExecutorOpt, "local"), ("address", AddressOpt, None),
               ("slurm_cluster", SlurmClusterOpt, "slurm"), ("slurm_partition", SlurmPartitionOpt, None),
               ("slurm_time", SlurmTimeOpt, 240), ("slurm_cpus", SlurmCpusOpt, 2), ("slurm_gpus", SlurmGpusOpt, 0),
               ("slurm_sbatch", SlurmSbatchOpt, None), ("dry_run", DryRunOpt, False), ("logger", LoggerOpt, None),
               ("drop_replay", DropReplayOpt, False))]


def harness_options(command: Callable[..., None]) -> Callable[..., None]:
    """Give `command` the options of every command that runs a suite on the harness (bench, tune),
    declared once in HARNESS; it receives them as `harness`, run_bench's keyword arguments."""

    @functools.wraps(command)
    def run(**options: Any) -> None:
        from priorzoo.bench.executors import SlurmOptions

        h = {p.name: options.pop(p.name) for p in HARNESS}
        slurm = SlurmOptions(h["slurm_cluster"], h["slurm_partition"], h["slurm_time"], h["slurm_cpus"],
                             h["slurm_gpus"], tuple(h["slurm_sbatch"] or ()))  # fmt: skip
        harness = {"device": h["device"], "workers": h["workers"], "group": h["group"], "executor": h["executor"],
                   "address": h["address"], "dry_run": h["dry_run"], "loggers": tuple(h["logger"] or ()),
                   "slurm": slurm, "live": sys.stdout.isatty(), "drop_replay": h["drop_replay"]}  # fmt: skip
        command(**options, harness=harness)

    own = [p for p in inspect.signature(command).parameters.values() if p.name != "harness"]
    run.__signature__ = inspect.Signature(own + HARNESS)
    return run


@app.command()
@resumable
@harness_options
def bench(
    suite: Annotated[Optional[str], typer.Argument(help="suite name in priorzoo/suites or a .toml path")] = None,
    prior: PriorOpt = None,
    tasks: Annotated[Optional[str], typer.Option(help="comma-separated tasks (default: the suite's)")] = None,
    variants: Annotated[Optional[str], typer.Option(help="comma-separated variant names (default: all)")] = None,
    seeds: Annotated[Optional[int], typer.Option(help="seeds per task x variant", callback=POSITIVE)] = None,
    frames: Annotated[Optional[int], typer.Option(help="frames per run", callback=POSITIVE)] = None,
    obs: Annotated[Optional[str], typer.Option(help="state or pixels (default: the scale's)")] = None,
    scale: Annotated[Optional[str], typer.Option(help="paper or cpu (default: paper on a GPU, else cpu)")] = None,
    out: Annotated[Optional[Path], typer.Option(help="results directory (re-running resumes it)")] = None,
    reuse: Annotated[Optional[list[Path]], typer.Option(metavar="DIR",
                                                        help="copy the finished runs of the same configuration "
                                                             "from another bench directory instead of training "
                                                             "them again (searched recursively); repeatable")] = None,
    video_every: Annotated[Optional[int], typer.Option(metavar="N", help=VIDEO_HELP + " (default: the suite's, else 1)",
                                                       callback=NON_NEGATIVE)] = None,
    *,
    harness: dict,
) -> None:
    """Run a suite of FAC variants over tasks x seeds; keep every result; render the report.
    On a terminal a live table shows each task x variant; otherwise one line per evaluation."""
    from priorzoo.bench.run import run_bench

    run_bench(suite, out, tuple(prior or ()), _names(tasks), _names(variants), seeds, frames, obs, scale,
              video_every=video_every, reuse=tuple(reuse or ()), **harness)  # fmt: skip


@app.command()
@resumable
@harness_options
def tune(
    suite: Annotated[str, typer.Argument(help="a tuning suite: its name or a .toml path (priorzoo/suites/tuning.toml)")] = "tuning",
    out: Annotated[Path, typer.Option(help="tuning directory (re-running resumes it)")] = Path("runs/tuning"),
    select_only: Annotated[bool, typer.Option("--select-only", help="train nothing: apply the rule to the runs "
                                              "finished so far (e.g. while another process tunes)")] = False,
    *,
    harness: dict,
) -> None:
    """Choose each method's CPU preset on the tuning tasks (outside the eight): run the suite's grid
    (the same budget per method), apply its fixed rule, write OUT/selection.md and OUT/winners.toml.
    Tasks, seeds and priors are the suite's own: a tuning budget cannot be changed from here."""
    from priorzoo.bench.tuning import run_tuning

    run_tuning(suite, out, select_only=select_only, **harness)


def _names(text: str | None) -> tuple[str, ...] | None:
    """A comma-separated option as names (None: not given)."""
    return tuple(t.strip() for t in text.split(",")) if text else None


@app.command()
def figures(
    results: Annotated[Path, typer.Argument(help="a bench directory or its results.csv")],
    out: Annotated[Path, typer.Option(help="report directory, e.g. reports/fig3")] = None,
    finished: Annotated[bool, typer.Option("--finished", help="only the runs that reached their frames (not those still running)")] = False,
) -> None:
    """Render success-rate curves, frames-to-threshold, IQM and improvement tables, and a report."""
    from priorzoo.bench.store import write_bench_report

    print(f"report: {write_bench_report(results, out=out or Path('reports') / 'figures', finished=finished)}")


@app.command("eval")
def eval_cmd(
    run: Annotated[Path, typer.Argument(help="a run directory of `priorzoo train` (or a bench's run)")],
    episodes: Annotated[int, typer.Option(help="evaluation episodes (the run's evaluation seeds 0 .. N-1)",
                                          callback=POSITIVE)] = 20,
    video: Annotated[Optional[Path], typer.Option(metavar="DIR", help="film every episode as DIR/episode_<i>.mp4")] = None,
    out: Annotated[Optional[Path], typer.Option(help="JSON result to write (default: RUN/evaluation.json)")] = None,
    threads: Annotated[int, typer.Option(help="torch threads (0: torch's default)", callback=NON_NEGATIVE)] = 0,
) -> None:
    """Rebuild a run's agent from its checkpoint and evaluate it: deterministic actor, the run's
    evaluation seeds, no prior; print and write the success rate, optionally film each episode."""
    import torch

    from priorzoo.evaluation import RESULT, evaluate

    if threads:
        torch.set_num_threads(threads)
    r = evaluate(run, episodes, video, out)
    print(f"{run}: {r['task']} ({r['method']}, --obs {r['obs']}) at frame {r['checkpoint_frame']}: success "
          f"{r['success_rate']:.0%} ({sum(s > 0.5 for s in r['successes']):g}/{episodes} episodes), "
          f"mean return {r['return']:.1f}")  # fmt: skip
    for path in r["videos"]:
        print(f"video: {path}")
    print(f"written: {out or run / RESULT}")


@app.command("export-oracle")
def export_oracle_cmd(
    run: Annotated[Path, typer.Argument(help="a run directory of `priorzoo train --obs state`, or an exported oracle")],
    out: Annotated[Path, typer.Option(help="where the oracle goes, e.g. reports/oracles/drawer-open")],
    span: Annotated[Optional[float], typer.Option(help="calibrate value=oracle@OUT to rise by this much from start "
                                                       "to goal along the value meter's expert episodes")] = None,
    span_like: Annotated[Optional[str], typer.Option(metavar="SPEC", help="--span: the rise of this value prior on "
                                                     "the oracle's task, read from --quality")] = None,
    quality: Annotated[Optional[Path], typer.Option(help="a `priorzoo priors eval --out` table, for --span-like")] = None,
) -> None:  # fmt: skip
    """Keep a trained state agent as an oracle value prior (`value=oracle@OUT`): its actor and
    critic and their calibration, ~1 MB, without the optimiser state and replay of the run."""
    from priorzoo.trained import export_oracle

    if (span_like is None) != (quality is None) or (span_like is not None and span is not None):
        raise UsageError("--span-like SPEC goes with --quality CSV (and no --span); --quality only with --span-like")
    if span_like is not None:
        from priorzoo.priors.quality import value_span
        from priorzoo.trained import read_oracle_task

        span = value_span(quality, span_like, read_oracle_task(run))
    print(f"oracle: {export_oracle(run, out, span).parent}")


@app.command()
def claims(
    reports: Annotated[Path, typer.Option(help="the folder holding one bench directory per figure")] = Path("reports"),
    out: Annotated[Optional[Path], typer.Option(help="the table (default: REPORTS/claims.md; a CSV beside it)")] = None,
) -> None:
    """Check each of the paper's claims against the figures' finished runs: measured numbers with
    CIs and a verdict per claim (priorzoo/bench/claims.py says how each is judged)."""
    from priorzoo.bench.claims import write_claims
    from priorzoo.checks import writable_file

    if not reports.is_dir():
        raise UsageError(f"--reports: '{reports}' is not a directory")
    out = writable_file(out or reports / "claims.md", "claims table")
    print(f"claims: {write_claims(reports, out, ' '.join(['priorzoo', *sys.argv[1:]]))}")


from priorzoo.distill.cli import app as distill_app  # noqa: E402  (typer commands of their own modules)
from priorzoo.hub_cli import cards, publish, pull  # noqa: E402

app.add_typer(distill_app, name="distill")
app.command()(publish)
app.command()(pull)
app.command()(cards)


def main(application: typer.Typer = app) -> None:
    """Run the CLI (`application`: another Typer app, for a command group run on its own)."""
    try:
        code = application(standalone_mode=False)  # typer turns Ctrl-C into exit code 130
    except Resumable:
        print("interrupted; progress up to the last checkpoint is kept: re-run the same command to resume",
              file=sys.stderr)  # fmt: skip
        sys.exit(130)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except OSError as e:
        if e.errno != errno.ENOSPC:
            raise
        # files are written whole or not at all (priorzoo.files.atomic_write): what was there stays
        where = f" writing '{e.filename}'" if e.filename else ""
        print(f"error: no space left on the device{where}; free some and re-run the same command to resume "
              "(a bench's finished runs need not keep their replay/: --drop-replay)", file=sys.stderr)  # fmt: skip
        sys.exit(1)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except typer.TyperException as e:  # typer's own usage errors (unknown option, bad type, ...)
        message = e.format_message() if hasattr(e, "format_message") else str(e)
        ctx = getattr(e, "ctx", None)
        hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        print(f"error: {message}{hint}", file=sys.stderr)
        sys.exit(getattr(e, "exit_code", 2))
    if code == 130:  # a command that keeps nothing of an interrupted call
        print("interrupted", file=sys.stderr)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
