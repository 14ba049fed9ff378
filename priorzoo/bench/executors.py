"""Run a list of RunSpecs: in a local process pool (spawn) or as Ray tasks, same results store."""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

from priorzoo.bench.store import is_finished, write_results, write_run_meta
from priorzoo.bench.suite import RunSpec
from priorzoo.errors import UsageError, unknown
from priorzoo.locks import DirLock

EXECUTORS = ("local", "ray")


def prior_sources(run: RunSpec) -> dict[str, str]:
    """kind -> the source each checkpoint-backed prior was loaded from (Hub: with its commit)."""
    from priorzoo.priors.spec import parse_spec

    sources = {}
    for kind, text in run.config.priors.items():
        spec = parse_spec(text)
        while spec.source is None and spec.base is not None:
            spec = spec.base
        if spec.source is not None and spec.source.startswith("hf:"):
            from priorzoo.hub import pinned_source  # resolves once per process: the run uses this commit

            sources[kind] = pinned_source(spec.source)
        elif spec.source is not None:
            sources[kind] = str(Path(spec.source).resolve())
    return sources


def run_one(run: RunSpec, root: Path, threads: int, cwd: str | None = None) -> str:
    """Train one run to completion (resuming it if it was started before). Runs in a worker;
    `cwd`: the bench's working directory, against which relative prior sources are resolved."""
    import torch

    from priorzoo.train import train

    if cwd is not None and os.path.isdir(cwd):
        os.chdir(cwd)
    torch.set_num_threads(threads)
    directory = run.directory(root)
    directory.mkdir(parents=True, exist_ok=True)
    # refused here if another trainer holds the directory, before run.json could relabel its results
    with DirLock(directory, "training run"):
        write_run_meta(run, directory, prior_sources(run))
    rows = train(run.config, directory, progress=True, bar=False, label=run.label)
    return f"{run.label}: success {rows[-1]['success_rate']:.0%} at frame {rows[-1]['frame']}"


def threads_per_worker(workers: int) -> int:
    return max(1, (os.cpu_count() or 1) // workers)


def execute(runs: list[RunSpec], root: Path, workers: int, executor: str = "local",
            address: str | None = None, log: Callable[[str], None] = print) -> int:  # fmt: skip
    """Run every unfinished run; returns how many failed. results.csv is refreshed as runs end."""
    if executor not in EXECUTORS:
        raise unknown("executor", executor, EXECUTORS)
    root = Path(root).resolve()  # Ray workers need not share our working directory
    todo = [r for r in runs if not is_finished(r, r.directory(root))]
    log(f"{len(runs)} runs, {len(runs) - len(todo)} already finished, {len(todo)} to run "
        f"({executor}, {workers} worker(s) x {threads_per_worker(workers)} thread(s))")  # fmt: skip
    write_results(root, runs)  # from the start: results.csv is there, and it is this command's
    if not todo:
        return 0
    run_all = _run_ray if executor == "ray" else _run_local
    return run_all(todo, runs, root, workers, address, log)


def _run_local(todo, runs, root, workers, address, log) -> int:
    failed, done, start = 0, 0, time.time()
    threads = threads_per_worker(workers)
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        pending = {pool.submit(run_one, r, root, threads): r for r in todo}
        try:
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    run = pending.pop(fut)
                    done += 1
                    try:
                        msg = fut.result()
                    except UsageError as e:  # e.g. another trainer holds this run's directory
                        failed += 1
                        msg = f"{run.label}: FAILED ({e})"
                    except Exception as e:  # a run's bug must not cost the others their results
                        failed += 1
                        msg = f"{run.label}: FAILED ({type(e).__name__}: {e})"
                    write_results(root, runs)
                    log(f"[{done}/{len(todo)}] {msg}  ({time.time() - start:.0f}s)")
        except KeyboardInterrupt:
            log("interrupted: workers checkpoint their current episode; re-run the same command to resume")
            pool.shutdown(wait=True, cancel_futures=True)
            write_results(root, runs)
            raise
    return failed


def ray_runtime_env() -> dict:
    """What every Ray worker gets: our MUJOCO_GL, and this checkout of priorzoo first on its path
    (on a cluster: the same clone path on every node, as the README says)."""
    checkout = str(Path(__file__).resolve().parents[2])
    return {"env_vars": {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
                         "PYTHONPATH": f"{checkout}{os.pathsep}${{PYTHONPATH}}"}}  # fmt: skip


def _run_ray(todo, runs, root, workers, address, log) -> int:
    try:
        import ray
    except ImportError:
        raise UsageError("--executor ray needs the 'ray' extra: pip install 'priorzoo[ray]'") from None
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False, runtime_env=ray_runtime_env())
    threads = threads_per_worker(workers) if address is None else 1
    remote = ray.remote(num_cpus=threads)(run_one)
    pending = {remote.remote(r, root, threads, os.getcwd()): r for r in todo}
    failed, done = 0, 0
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        run = pending.pop(ready[0])
        done += 1
        try:
            msg = ray.get(ready[0])
        except Exception as e:
            failed += 1
            msg = f"{run.label}: FAILED ({type(e).__name__}: {str(e).splitlines()[0]})"
        write_results(root, runs)
        log(f"[{done}/{len(todo)}] {msg}")
    return failed
