"""One bench, start to end: expand a suite, run what is unfinished, refresh the results table,
the prior lines and the report. `priorzoo bench` and `priorzoo.run_suite` both call `run_bench`."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from priorzoo.agent.device import AUTO
from priorzoo.bench.executors import EXECUTORS, SlurmOptions, bench_device, execute
from priorzoo.bench.store import prior_lines, reuse_finished, run_status, write_bench_report, write_results
from priorzoo.bench.suite import DEFAULT_SUITE, expand, load_suite
from priorzoo.checks import creatable_dir, writable_dir
from priorzoo.errors import UsageError, unknown
from priorzoo.locks import DirLock
from priorzoo.machine import usable_cpus

# Seeds side by side per worker on a CPU: 1.17x finished runs per hour in fp32, 1.5x with --bf16
# (benchmarks/bench_throughput.py, reports/throughput.md); a suite's 3 seeds make one group.
GROUP_CPU = 3


def run_bench(suite: str | None = None, out: Path | None = None, priors: tuple[str, ...] = (),
              tasks: tuple[str, ...] | None = None, variants: tuple[str, ...] | None = None,
              seeds: int | None = None, frames: int | None = None, obs: str | None = None,
              scale: str | None = None, workers: int = 2, executor: str = "local", address: str | None = None,
              dry_run: bool = False, loggers: tuple[str, ...] = (), video_every: int | None = None,
              live: bool = False, group: int | None = None, reuse: tuple[Path, ...] = (),
              device: str = AUTO, slurm: SlurmOptions | None = None, drop_replay: bool = False,
              log: Callable[[str], None] = print) -> Path | None:  # fmt: skip
    """Run (or resume) a suite into `out`; returns its results.csv (None for a dry run). Raises
    UsageError when runs failed, after everything else is written. `loggers`: tensorboard, wandb
    (priorzoo.tracking); `live`: a live table instead of one line per evaluation; `group`: up to
    this many seeds of one configuration train side by side in one worker (default: `GROUP_CPU`
    without a GPU, else 1); `reuse`: other bench directories whose finished runs of the same
    configuration are copied instead of trained again (`priorzoo.bench.store.reuse_finished`);
    `device`: where the runs train (auto: every GPU torch sees, one per worker in turn, else the
    CPU; priorzoo.bench.executors.worker_devices); `slurm`: how `executor="slurm"` submits its job
    array (priorzoo.bench.executors.SlurmOptions); `drop_replay`: delete each run's replay/ once it
    has finished, so that a long campaign does not fill the disk (priorzoo.bench.executors.execute)."""
    import torch

    if executor not in EXECUTORS:  # before --out is created
        raise unknown("executor", executor, EXECUTORS)
    if executor == "slurm":
        (slurm or SlurmOptions()).check()
    on_gpu = bench_device(device, executor, address).type == "cuda"  # a device this machine lacks: refused here
    s = load_suite(suite or DEFAULT_SUITE)
    scale = scale or ("paper" if on_gpu else "cpu")
    group = group or (1 if on_gpu else GROUP_CPU)
    runs = expand(s, scale, tuple(priors), tasks, seeds, frames, obs, variants, video_every)
    out = Path(out) if out is not None else Path("runs") / "bench" / f"{s.name}-{scale}"
    cores = usable_cpus()
    hw = f"{cores} CPU core{'s' if cores > 1 else ''}, no GPU" if not torch.cuda.is_available() else \
        f"GPU {torch.cuda.get_device_name()}{'' if on_gpu else ' (not used: --device cpu)'}"  # fmt: skip
    log(f"suite {s.name} ({s.description}); scale {scale} ({hw}); {len(runs)} runs -> {out}")
    for root in reuse:  # a dry run checks them too
        if not Path(root).is_dir():
            raise UsageError(f"--reuse: '{root}' is not a directory")
    if dry_run:  # each run as OUT holds it now (before any --reuse copies)
        creatable_dir(out, "bench directory")
        status = [run_status(r, r.directory(out)) for r in runs]
        width = max([60, *(len(r.label) for r in runs)])  # the status column lines up under a long label
        for r, st in zip(runs, status):
            log(f"  {r.label:<{width}} {st:<18} {r.config.obs} {r.config.frames} frames  "
                f"{' '.join(map(str, r.config.priors.values()))}")  # fmt: skip
        finished, new = status.count("finished"), status.count("new")
        log(f"in {out}: {finished} finished, {len(status) - finished - new} to resume, {new} new")
        return None
    writable_dir(out, "bench directory")
    with DirLock(out, "bench"):
        reuse_finished(runs, out, list(reuse), log)
        failed = execute(runs, out, workers, executor, address, log=log, loggers=loggers, live=live, group=group,
                         device=device, slurm=slurm, drop_replay=drop_replay)  # fmt: skip
        results = write_results(out, runs)
        log(f"results: {results}")
        for task in sorted({r.task for r in runs}):  # the suite's lines and every policy prior used
            used = (r.config.priors["policy"] for r in runs if r.task == task)
            prior_lines(out, tuple(dict.fromkeys((*s.lines, *(str(p) for p in used if p.name != "none")))), [task])
        try:
            log(f"report: {write_bench_report(out, {'scale': scale})}")
        except UsageError as e:  # e.g. every run failed: say so below, not 'no rows'
            if not failed:
                raise
            log(f"report: not written ({e})")
    if "tensorboard" in loggers:
        log(f"curves: tensorboard --logdir {out}")
    if "wandb" in loggers and os.environ.get("WANDB_MODE") == "offline":
        log(f"W&B: upload the offline runs with `wandb sync {out}/runs/*/*/*/*/wandb/offline-run-*`")
    if failed:
        raise UsageError(f"{failed} run(s) failed; see the messages above and re-run to retry them")
    return results
