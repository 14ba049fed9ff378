"""Run a list of RunSpecs: in a local process pool (spawn), as Ray tasks, or as one SLURM job
array (submitit); the same run directories, results store, stop file and resume semantics."""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import multiprocessing as mp
import os
import re
import shutil
import time
from collections.abc import Callable, Mapping
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

import torch

from priorzoo.agent.device import AUTO
from priorzoo.bench.monitor import POLL_S, BenchMonitor
from priorzoo.bench.store import has_checkpoint, is_finished, recorded_weights, write_results, write_run_meta
from priorzoo.bench.suite import RunSpec
from priorzoo.checkpoint import checkpoints_change
from priorzoo.checks import writable_dir
from priorzoo.config import check_device
from priorzoo.errors import UsageError, unknown
from priorzoo.interrupts import StopRequest
from priorzoo.locks import DirLock
from priorzoo.machine import usable_cpus
from priorzoo.priors.registry import checkpoint_spec, local_checkpoint
from priorzoo.priors.set import checkpoint_weights
from priorzoo.rundir import REPLAY, checkpoint_counters
from priorzoo.tracking.loggers import Tracking

EXECUTORS = ("local", "ray", "slurm")
SLURM_CLUSTERS = ("slurm", "local")  # local: submitit runs the same job array as processes here


def checkpoint_sources(run: RunSpec) -> dict[str, str]:
    """kind -> the `@SOURCE` text of each checkpoint-backed prior of a run (a base's included)."""
    found = {kind: checkpoint_spec(spec) for kind, spec in run.config.priors.items()}
    return {kind: spec.source for kind, spec in found.items() if spec is not None and spec.source is not None}


def resolve_sources(runs: list[RunSpec]) -> dict[str, str]:
    """Resolve every checkpoint the runs load once, here, before any of them starts (their specs
    were only validated, priorzoo.priors.registry.validate): a missing local or shipped checkpoint
    stops the bench in one line, not each of its runs; each Hub source is downloaded once, by this
    process. Returns Hub source text -> commit sha: the workers load these commits
    (`sources.pin_sources`), so a branch that moves while the bench runs cannot give its runs
    different weights."""
    from priorzoo.sources import is_hub_source, resolve_hub_source

    for spec in dict.fromkeys(spec for r in runs for spec in r.config.priors.values()):
        local_checkpoint(spec)  # raises UsageError where it is missing
    texts = sorted({t for r in runs for t in checkpoint_sources(r).values() if is_hub_source(t)})
    return {t: resolve_hub_source(t)[1] for t in texts}


def prior_sources(run: RunSpec, pins: dict[str, str]) -> dict[str, str]:
    """kind -> where each checkpoint-backed prior is loaded from: a Hub source as its pinned
    commit `hf:ORG/NAME@<sha>`, a local path made absolute."""
    from priorzoo.sources import at_commit, is_hub_source

    return {kind: at_commit(text, pins[text]) if is_hub_source(text) else str(Path(text).resolve())
            for kind, text in checkpoint_sources(run).items()}  # fmt: skip


def started_pins(run: RunSpec, directory: Path) -> dict[str, str]:
    """The Hub commits a run already started with (its run.json): a resumed run keeps its weights
    even if a later bench resolved its branch to a newer commit."""
    from priorzoo.sources import is_commit, is_hub_source, parse_hub_source

    path = directory / "run.json"
    recorded = json.loads(path.read_text()).get("sources", {}) if path.is_file() else {}
    pins = {}
    for kind, text in checkpoint_sources(run).items():
        if is_hub_source(text) and is_hub_source(recorded.get(kind, "")):
            revision = parse_hub_source(recorded[kind])[1]
            if is_commit(revision):
                pins[text] = revision
    return pins


# in the bench directory once the bench is interrupted: every worker sees it, a Ray worker on
# another node too (they share --out), and stops after its episode; a queued group does not start
STOP_FILE = ".stop"


def run_tracking(run: RunSpec, loggers: tuple[str, ...]) -> Tracking:
    """How a bench run appears in TensorBoard (its own event folder under its run directory, so
    `tensorboard --logdir OUT` lists every run by suite/task/variant/seed) and in W&B (named by
    its label, grouped by suite/task/variant so that seeds aggregate, tagged with each part)."""
    return Tracking(loggers, name=run.label, group=f"{run.suite}/{run.task}/{run.variant}", job_type=run.variant,
                    tags=(run.suite, run.task, run.variant, f"seed{run.seed}"), quiet=True)  # fmt: skip


# ---- devices ----------------------------------------------------------------------------------
EGL_DEVICE_ENV = "MUJOCO_EGL_DEVICE_ID"


def bench_device(name: str, executor: str, address: str | None) -> torch.device:
    """The device the bench's runs train on, checked before anything starts. A Ray cluster's
    GPUs may lie on other nodes than this one: there `cuda` is taken as given, and checked
    against the cluster once Ray is up (`ray_resources`)."""
    if executor == "ray" and address is not None and name == "cuda":
        return torch.device("cuda")
    return check_device(name)


def worker_devices(device: torch.device, spread: bool, workers: int, gpus: int) -> list[str]:
    """The device of each local worker: with `spread` (the bench was given `auto` or `cuda`,
    no index) worker k trains on GPU k mod `gpus`; otherwise every worker on `device`."""
    if device.type != "cuda" or not spread:
        return [str(device)] * workers
    return [f"cuda:{k % gpus}" for k in range(workers)]


def render_device_env(device: torch.device, environ: Mapping[str, str] = os.environ) -> dict[str, str]:
    """MUJOCO_EGL_DEVICE_ID for a worker training on `device`, so that MuJoCo renders on the
    worker's own GPU rather than on the first EGL device (Mesa's software renderer where NVIDIA's
    EGL library is missing). EGL numbers every GPU of the machine (in NVIDIA's order, which is
    CUDA's on a machine of identical GPUs), CUDA only those CUDA_VISIBLE_DEVICES leaves (Ray
    sets it per task): the index is mapped through it. Nothing on the CPU, where the user set the
    variable, or where CUDA_VISIBLE_DEVICES names GPUs by UUID."""
    if device.type != "cuda" or EGL_DEVICE_ENV in environ:
        return {}
    visible = [v.strip() for v in environ["CUDA_VISIBLE_DEVICES"].split(",")] \
        if "CUDA_VISIBLE_DEVICES" in environ else None  # fmt: skip
    index = device.index or 0
    if visible is None:
        return {EGL_DEVICE_ENV: str(index)}
    return {EGL_DEVICE_ENV: visible[index]} if index < len(visible) and visible[index].isdigit() else {}


def ray_resources(device: torch.device, threads: int, workers: int, cluster_gpus: float) -> dict[str, float]:
    """What each Ray task asks for. On CUDA a share of a GPU: Ray hides from a task every GPU it
    did not ask for (an empty CUDA_VISIBLE_DEVICES), so without one a GPU bench would train on
    the CPUs. `workers` tasks share the GPUs when there are fewer, else each gets a whole one;
    each task runs in a fresh worker process (`max_calls`), whose renderer then uses its GPU."""
    if device.type != "cuda":
        return {"num_cpus": threads}
    if cluster_gpus < 1:
        raise UsageError("--device cuda: the Ray cluster has no GPU (ray.cluster_resources() counts none); "
                         "use --device cpu or add GPU nodes")  # fmt: skip
    return {"num_cpus": threads, "num_gpus": min(1.0, cluster_gpus / workers), "max_calls": 1}


def run_group(runs: list[RunSpec], root: Path, threads: int, pins: dict[str, str], cwd: str | None = None,
              loggers: tuple[str, ...] = (), device: str = AUTO) -> list[str] | None:  # fmt: skip
    """Train runs that differ only in their seed to completion, side by side in this process
    (priorzoo.trainer.Trainer; one run is a group of one), resuming those started before. Runs in
    a worker; `pins`: the bench's Hub commits (`resolve_sources`); `cwd`: the bench's working
    directory, against which relative prior sources are resolved; `loggers`: beyond the CSVs;
    `device`: the worker's (its config.json records it; the run id leaves it out).
    Returns a line per run; None: not started, the bench was interrupted (a group already queued
    to this worker when Ctrl-C came). The worker prints no progress of its own: the bench's
    monitor reads it from the run directories."""
    stop_file = Path(root) / STOP_FILE
    if stop_file.exists():
        return None
    from priorzoo.sources import pin_sources
    from priorzoo.trainer import train_group

    if cwd is not None and os.path.isdir(cwd):
        os.chdir(cwd)
    torch.set_num_threads(threads)
    resolved = check_device(device)  # here: a Ray task sees its own GPU only, as cuda:0
    os.environ.update(render_device_env(resolved))  # before this process's first render
    runs = [dataclasses.replace(r, config=dataclasses.replace(
        r.config, agent=dataclasses.replace(r.config.agent, device=str(resolved)))) for r in runs]  # fmt: skip
    directories = [r.directory(root) for r in runs]
    for run, directory in zip(runs, directories):
        directory.mkdir(parents=True, exist_ok=True)
        # refused here if another trainer holds the directory, before run.json could relabel its results
        with DirLock(directory, "training run"):
            run_pins = {**pins, **started_pins(run, directory)}
            pin_sources(run_pins)
            write_run_meta(run, directory, prior_sources(run, run_pins))
    try:
        # `stop`: the bench's own process may be the only one signalled (`kill -INT PID`, a scheduler)
        results = train_group([r.config for r in runs], directories, progress=False,
                              labels=[r.label for r in runs], trackings=[run_tracking(r, loggers) for r in runs],
                              stop=stop_file.exists)  # fmt: skip
    except KeyboardInterrupt:
        # Ctrl-C reached this worker too: the groups queued to it must not start, even when it
        # finishes its episode before the bench's process gets to write the file (a loaded machine)
        stop_file.touch()
        raise
    return [f"{r.label}: success {rows[-1]['success_rate']:.0%} at frame {rows[-1]['frame']}"
            for r, rows in zip(runs, results)]  # fmt: skip


def group_runs(runs: list[RunSpec], root: Path, size: int) -> list[list[RunSpec]]:
    """Split runs into groups of at most `size` that may train side by side: the same config up to
    the seed, resuming from the same point. Order is kept (a group sits where its first run was)."""
    if size == 1:  # no checkpoint needs reading to know that every run trains alone
        return [[run] for run in runs]
    groups: dict[tuple, list[list[RunSpec]]] = {}
    order: list[list[RunSpec]] = []
    for run in runs:
        key = (dataclasses.replace(run.config, seed=0).dumps(), checkpoint_counters(run.directory(root)).point)
        open_groups = groups.setdefault(key, [])
        if not open_groups or len(open_groups[-1]) >= size:
            open_groups.append([])
            order.append(open_groups[-1])
        open_groups[-1].append(run)
    return order


def threads_per_worker(workers: int) -> int:
    return max(1, usable_cpus() // workers)


@dataclass(frozen=True)
class SlurmOptions:
    """How `--executor slurm` submits: one job array per bench, one array task per group of runs."""

    cluster: str = "slurm"  # or "local": submitit's local executor (the same array as processes here)
    partition: str | None = None
    time: int = 240  # minutes per array task; at the limit SLURM stops it, and it is requeued (resuming)
    cpus_per_task: int = 2  # also the task's torch threads
    gpus_per_task: int = 0
    sbatch: tuple[str, ...] = ()  # further sbatch flags, KEY=VALUE (e.g. account=rl, qos=low)

    def additional(self) -> dict[str, str]:
        """The extra sbatch flags as submitit's `slurm_additional_parameters`."""
        flags = {}
        for flag in self.sbatch:
            key, sep, value = flag.partition("=")
            if not sep or not key.strip() or not value.strip():
                raise UsageError(f"--slurm-sbatch '{flag}' is not KEY=VALUE; accepted: an sbatch long option "
                                 "without its dashes and its value, e.g. account=rl or qos=low")  # fmt: skip
            flags[key.strip().lstrip("-").replace("-", "_")] = value.strip()
        return flags

    def check(self) -> None:
        """Everything a submission needs, before any run directory or job exists."""
        if self.cluster not in SLURM_CLUSTERS:
            raise unknown("SLURM cluster", self.cluster, SLURM_CLUSTERS)
        self.additional()
        try:
            import submitit  # noqa: F401
        except ImportError:
            raise UsageError("--executor slurm needs the 'slurm' extra: pip install 'priorzoo[slurm]'") from None
        if self.cluster == "slurm" and shutil.which("sbatch") is None:
            raise UsageError("--executor slurm: no SLURM on this machine (sbatch not found); run the bench on a "
                             "login node, or use --slurm-cluster local to run the same job array here")  # fmt: skip


def execute(runs: list[RunSpec], root: Path, workers: int, executor: str = "local",
            address: str | None = None, log: Callable[[str], None] = print, loggers: tuple[str, ...] = (),
            live: bool = False, group: int = 1, device: str = AUTO, slurm: SlurmOptions | None = None,
            drop_replay: bool = False) -> int:  # fmt: skip
    """Run every unfinished run; returns how many failed. results.csv is refreshed as runs end.
    `live`: a live table of the runs (priorzoo.bench.monitor); else plain lines through `log`.
    `group`: at most this many runs that differ only in their seed train side by side in one
    worker (priorzoo.trainer.Trainer). `device`: where they train (`worker_devices`; on Ray and
    SLURM, the scheduler picks each task's GPU). `slurm`: how the slurm executor submits
    (`workers` is then the most array tasks running at once). `drop_replay`: delete each run's
    replay/ once it has finished (it can then neither continue to more frames nor calibrate an
    oracle value; its results and checkpoint stay)."""
    if executor not in EXECUTORS:
        raise unknown("executor", executor, EXECUTORS)
    slurm = slurm or SlurmOptions()
    if executor == "slurm":
        slurm.check()
    chosen = bench_device(device, executor, address)
    root = writable_dir(Path(root), "bench directory").resolve()  # Ray workers need not share our cwd
    finished = [is_finished(r, r.directory(root)) for r in runs]
    todo = [r for r, done in zip(runs, finished) if not done]
    pins = resolve_sources(todo)  # before anything is written
    for run in (r for r, done in zip(runs, finished) if done):
        recorded = recorded_weights(run.directory(root))
        if recorded is not None and (change := checkpoints_change(recorded, checkpoint_weights(run.config.priors))):
            log(f"{run.label}: finished, but {change}: its results stay as trained (move its directory away "
                "to train it again)")  # fmt: skip
    groups = group_runs(todo, root, group)
    workers = min(workers, max(1, len(groups)))  # a worker with nothing to run would hold its cores idle
    if executor == "local":
        gpus = torch.cuda.device_count() if chosen.type == "cuda" else 0
        devices = worker_devices(chosen, device in (AUTO, "cuda"), workers, gpus)
        where = ", ".join(dict.fromkeys(devices))
    else:  # Ray and SLURM give each task its GPU
        devices, where = [], f"cuda (the GPUs {executor} gives)" if chosen.type == "cuda" else "cpu"
    threads = slurm.cpus_per_task if executor == "slurm" else threads_per_worker(workers)
    resuming = sum(has_checkpoint(r.directory(root)) for r in todo)
    log(f"{len(runs)} runs, {len(runs) - len(todo)} already finished, {len(todo)} to run"
        + (f", {resuming} of them resuming" if resuming else "")
        + f" ({executor}, {workers} worker(s) x {threads} thread(s) on {where}"
        + (f", {len(groups)} group(s) of up to {group} seeds" if group > 1 else "") + ")")  # fmt: skip
    write_results(root, runs)  # from the start: results.csv is there, and it is this command's
    (root / STOP_FILE).unlink(missing_ok=True)  # an interrupted bench's, before this one's runs start
    if not todo:
        return 0
    for text, sha in pins.items():
        log(f"{text} -> commit {sha} (the runs this bench starts load it; a resumed run keeps its own)")
    with BenchMonitor(todo, root, live, log) as monitor, StopRequest() as stop_request:
        tally = _Tally(len(todo), runs, root, monitor, drop_replay, stop_request)
        if executor == "slurm":
            failed = _run_slurm(groups, runs, root, workers, slurm, tally, pins, tuple(loggers))
        elif executor == "ray":
            failed = _run_ray(groups, runs, root, workers, address, tally, pins, tuple(loggers), chosen)
        else:
            failed = _run_local(groups, runs, root, workers, tally, pins, tuple(loggers), devices)
    if tally.full_disk is not None:  # the last group found it: the CLI's one line says what to do
        raise tally.full_disk
    return failed


def _stop_workers(root: Path, tally: _Tally) -> None:
    if tally.full_disk is not None:
        tally.monitor.log("no space left on the device: the other workers stop at their current episode")
    else:
        tally.monitor.log("stopping: workers checkpoint their current episode; re-run the same command to resume")
    (root / STOP_FILE).touch()


# the worker's last traceback line, as a SLURM array task's error (submitit's FailedJobError) keeps it
_FULL_DISK_TEXT = re.compile(rf"^\w*Error: \[Errno {errno.ENOSPC}\] [^\n]*?(?:: '(?P<file>[^'\n]*)')?$", re.M)


def full_disk_error(e: BaseException) -> OSError | None:
    """The full disk `e` reports, as an OSError naming the file it could not write (None: it is
    another error). A SLURM array task's error holds only the text of the worker's traceback."""
    if isinstance(e, OSError):
        return e if e.errno == errno.ENOSPC else None
    if type(e).__module__.startswith("submitit") and (found := _FULL_DISK_TEXT.search(str(e))):
        return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), found["file"])
    return None


class _Tally:
    """Counts finished runs and reports each group's result through the monitor; `drop_replay`:
    deletes a finished run's replay/ (most of its disk: ~0.5 GB a 100k-frame state run).
    `stop_asked` tells the executors to stop every worker at its next checkpoint: on Ctrl-C or
    SIGTERM, and once a run has found the disk full (each later group would only fail the same
    way); `stop_error` is what they then raise."""

    def __init__(self, todo: int, runs: list[RunSpec], root: Path, monitor: BenchMonitor, drop_replay: bool,
                 request: StopRequest) -> None:  # fmt: skip
        self.todo, self.runs, self.root, self.monitor, self.drop_replay = todo, runs, root, monitor, drop_replay
        self.request, self.full_disk = request, None
        self.done, self.failed, self.start = 0, 0, time.time()

    def stop_asked(self) -> bool:
        return self.request.asked or self.full_disk is not None

    def stop_error(self) -> BaseException:
        return self.full_disk or KeyboardInterrupt()

    def note(self, e: BaseException) -> BaseException:
        """Remember a full disk (a Ray task's error wraps the worker's as `cause`); returns the error
        to report: a SLURM task's full disk as the OSError it was, not submitit's wrapper."""
        full = full_disk_error(getattr(e, "cause", e))
        if self.full_disk is None:
            self.full_disk = full
        return full or e

    def group_done(self, group: list[RunSpec], result: Callable[[], list[str] | None]) -> None:
        try:
            lines, ok = result(), True
            if lines is None:  # not started: the stop file came first (Ctrl-C); nothing to count
                return
        except UsageError as e:  # e.g. another trainer holds a run's directory
            lines, ok = [f"{r.label}: FAILED ({e})" for r in group], False
        except Exception as e:  # a run's bug must not cost the others their results
            shown = self.note(e)
            first = str(shown).splitlines()[0] if str(shown) else ""
            lines, ok = [f"{r.label}: FAILED ({type(shown).__name__}: {first})" for r in group], False
        for run, line in zip(group, lines):
            if ok and self.drop_replay and is_finished(run, directory := run.directory(self.root)):
                shutil.rmtree(directory / REPLAY, ignore_errors=True)
            self.done += 1
            self.failed += not ok
            self.monitor.finished(run, ok)
            self.monitor.log(f"[{self.done}/{self.todo}] {line}  ({time.time() - self.start:.0f}s)")
        try:
            write_results(self.root, self.runs)
        except OSError as e:
            self.note(e)
            raise


def _run_local(groups, runs, root, workers, tally, pins, loggers, devices: list[str]) -> int:
    """One process per worker, each on its own device for life (MuJoCo makes its EGL display
    once per process), handed its next group when it is done with one."""
    monitor = tally.monitor
    threads = threads_per_worker(workers)
    queue, pending = list(groups), {}
    with contextlib.ExitStack() as stack:
        pools = [stack.enter_context(ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"))) for _ in devices]

        def give(worker: int) -> None:
            if queue and not tally.stop_asked():
                g = queue.pop(0)
                fut = pools[worker].submit(run_group, g, root, threads, pins, loggers=loggers, device=devices[worker])
                pending[fut] = (g, worker)

        for worker in range(len(pools)):
            give(worker)
        try:
            while pending:
                if tally.stop_asked():
                    raise tally.stop_error()
                finished, _ = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
                monitor.poll()
                for fut in finished:  # a worker that got Ctrl-C too raises KeyboardInterrupt here
                    g, worker = pending.pop(fut)
                    tally.group_done(g, fut.result)
                    give(worker)
        except (KeyboardInterrupt, OSError):  # OSError: e.g. a full disk writing results.csv
            _stop_workers(root, tally)
            for pool in pools:
                pool.shutdown(wait=True, cancel_futures=True)
            write_results(root, runs)
            raise
    return tally.failed


def ray_runtime_env() -> dict:
    """What every Ray worker gets: our MUJOCO_GL, and this checkout of priorzoo first on its path
    (on a cluster: the same clone path on every node, as the README says)."""
    from priorzoo.paths import SOURCE_ROOT

    checkout = str(SOURCE_ROOT)
    return {"env_vars": {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
                         "PYTHONPATH": f"{checkout}{os.pathsep}${{PYTHONPATH}}"}}  # fmt: skip


def _run_ray(groups, runs, root, workers, address, tally, pins, loggers, device: torch.device) -> int:
    try:
        import ray
    except ImportError:
        raise UsageError("--executor ray needs the 'ray' extra: pip install 'priorzoo[ray]'") from None
    threads = threads_per_worker(workers) if address is None else 1
    local = {}
    if address is None:  # a local instance: Ray nices its workers, so any other load would starve the runs
        os.environ.setdefault("RAY_worker_niceness", "0")
        # and counts every core of the machine, also those a `taskset` leaves out: --workers groups at once
        local = {"num_cpus": workers * threads}
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False, runtime_env=ray_runtime_env(), **local)
    remote = ray.remote(**ray_resources(device, threads, workers, ray.cluster_resources().get("GPU", 0)))(run_group)
    pending = {remote.remote(g, root, threads, pins, os.getcwd(), loggers, device.type): g for g in groups}
    monitor = tally.monitor
    while pending:
        if tally.stop_asked():  # Ray's workers are not in our process group: only the stop file tells them
            _stop_workers(root, tally)
            ray.wait(list(pending), num_returns=len(pending))  # each checkpoints, or returns unstarted
            write_results(root, runs)
            raise tally.stop_error()
        ready, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_S)
        monitor.poll()
        if ready:
            tally.group_done(pending.pop(ready[0]), lambda ref=ready[0]: ray.get(ref))
    return tally.failed


SLURM_LOGS = "slurm"  # OUT/slurm/<job id>_<array index>_*: each array task's stdout, stderr and result


def _requeueing():
    """run_group as a submitit Checkpointable: when SLURM preempts an array task or its time runs
    out, submitit requeues it with the same arguments, and the rerun resumes every run of its
    group from its last checkpoint (as a re-run bench does)."""
    import submitit

    class RequeuedGroup(submitit.helpers.Checkpointable):
        def __call__(self, *args):
            return run_group(*args)

    return RequeuedGroup()


def _run_slurm(groups, runs, root, workers, slurm: SlurmOptions, tally, pins, loggers) -> int:
    import submitit

    monitor = tally.monitor
    executor = submitit.AutoExecutor(folder=root / SLURM_LOGS, cluster=slurm.cluster)
    executor.update_parameters(name=f"priorzoo-{root.name}", timeout_min=slurm.time, cpus_per_task=slurm.cpus_per_task,
                               gpus_per_node=slurm.gpus_per_task, tasks_per_node=1, nodes=1,
                               slurm_array_parallelism=workers, slurm_partition=slurm.partition,
                               slurm_additional_parameters=slurm.additional())  # fmt: skip
    task = _requeueing()
    with executor.batch():  # one job array: one task per group
        jobs = [executor.submit(task, g, root, slurm.cpus_per_task, pins, os.getcwd(), loggers) for g in groups]
    monitor.log(f"submitted job array {jobs[0].job_id.split('_')[0]} ({len(jobs)} task(s)); logs in "
                f"{root / SLURM_LOGS}")  # fmt: skip
    pending = dict(zip(jobs, groups))
    while pending:
        if tally.stop_asked():  # array tasks run under SLURM, in no process group of ours: the stop file tells them
            _stop_workers(root, tally)
            for job in pending:
                if job.state == "PENDING":  # not started: it would only find the stop file
                    job.cancel(check=False)
            for job in pending:
                job.wait()
            write_results(root, runs)
            raise tally.stop_error()
        for job in [j for j in pending if j.done()]:
            tally.group_done(pending.pop(job), job.result)
        monitor.poll()
        time.sleep(POLL_S)
    return tally.failed
