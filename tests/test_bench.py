"""The benchmark harness: suites, the results store, kill/resume of a whole bench, locks, the
Ray executor and `priorzoo figures`. The benches run a tiny suite (1 task x 3 variants x 1 seed,
1000 frames, hyperparameters set by the suite's `train` table) through the real CLI."""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import ROOT, assert_cli_usage_error, one_line_error, popen_cli, run_cli, subprocess_env

from priorzoo.bench.executors import execute, full_disk_error, ray_runtime_env, run_tracking
from priorzoo.bench.monitor import BenchMonitor
from priorzoo.bench.store import (
    RESULT_COLUMNS,
    collect,
    finished_rows,
    is_finished,
    last_eval_frame,
    reuse_finished,
    write_bench_report,
    write_results,
)
from priorzoo.bench.suite import SCALES, available_suites, expand, load_suite
from priorzoo.errors import UsageError
from priorzoo.machine import usable_cpus
from priorzoo.methods import PRESETS
from priorzoo.rundir import CHECKPOINT, REPLAY
from priorzoo.tasks import PAPER_TASKS

FRAMES, EVAL_EVERY = 1000, 500
EVAL_FRAMES = [0, 500, 1000]
TRAIN = 'num_seed_frames = 250\nbatch_size = 32\nhidden_dim = 32\nreplay_capacity = 20000\n'
VARIANTS = {  # name -> the TOML lines of its table
    "FAC": "",
    "no policy prior": 'priors = ["policy=none"]\n',
    "DrQ-v2 (dense)": 'method = "drqv2"\n',
}
# what each variant's priors resolve to (the suite's [defaults] name state-only policy and value priors)
EXPECTED = {
    "FAC": ("fac", "discretized", "goal-distance", "env"),
    "no policy prior": ("fac", "none", "goal-distance", "env"),
    "DrQ-v2 (dense)": ("drqv2", "none", "none", "none"),
}


def suite_toml(name: str = "tiny", variants: dict[str, str] = VARIANTS, tasks=("drawer-close",), seeds: int = 1,
               defaults=("policy=discretized", "value=goal-distance"), train: str = TRAIN) -> str:  # fmt: skip
    scale = (f"obs = \"state\"\nframes = {FRAMES}\nseeds = {seeds}\ntasks = {json.dumps(list(tasks))}\n"
             f"eval_every = {EVAL_EVERY}\neval_episodes = 2\n")  # fmt: skip
    text = f'name = "{name}"\ndescription = "harness test"\n'
    for s in ("paper", "cpu"):
        text += f"[scales.{s}]\n{scale}[scales.{s}.train]\n{train}"
    text += f"[defaults]\npriors = {json.dumps(list(defaults))}\n"
    for v, body in variants.items():
        text += f'[[variants]]\nname = "{v}"\n{body}'
    return text


@pytest.fixture(scope="module")
def suites(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("suites")
    (d / "tiny.toml").write_text(suite_toml())
    # the same suite (same name, same first two variants): the same run directories and run_ids
    (d / "tiny2.toml").write_text(suite_toml(variants={k: VARIANTS[k] for k in list(VARIANTS)[:2]}))
    return {"tiny": d / "tiny.toml", "tiny2": d / "tiny2.toml"}


def bench_args(suite: Path, out: Path, *extra: str) -> list[str]:
    return ["bench", str(suite), "--out", str(out), "--workers", "2", "--scale", "cpu", *extra]


def listed_status(line: str) -> str:
    """A dry run's status column: after the 2-space indent and the 60 columns of the run's label."""
    return line[63:81].strip()


def read_results(path: Path) -> pd.DataFrame:
    return pd.read_csv(path, dtype={"run_id": str, "sources": str})  # a run_id may be all digits


def comparable(df: pd.DataFrame) -> pd.DataFrame:
    """Everything but the wall time (which differs between two benches of the same runs)."""
    return df.drop(columns="wall_time").sort_values(["variant", "seed", "frame"], ignore_index=True)


@pytest.fixture(scope="module")
def reference(suites, tmp_path_factory) -> Path:
    """An uninterrupted bench of the tiny suite (3 runs, 2 workers), through the real CLI, with
    TensorBoard logging and videos (the default); its stdout (a pipe: not a terminal) is kept
    beside it in stdout.txt."""
    out = tmp_path_factory.mktemp("ref") / "bench"
    res = run_cli(*bench_args(suites["tiny"], out, "--logger", "tensorboard"), timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "3 runs, 0 already finished, 3 to run" in res.stdout, res.stdout
    (out.parent / "stdout.txt").write_text(res.stdout)
    return out


# ---------------------------------------------------------------------------------- suites


@pytest.mark.parametrize("name", [n for n in available_suites() if n != "fig5"])
@pytest.mark.parametrize("scale", SCALES)
def test_shipped_suite_expands(name, scale):
    suite = load_suite(name)
    if scale not in suite.scales:  # cpu scale only: a tuning suite, or variants that all pin a state preset
        pinned = all(v.preset not in (None, "paper") for v in suite.variants)
        assert scale == "paper" and (suite.tuning is not None or pinned)
        return
    sc = suite.scales[scale]
    runs = expand(suite, scale)
    variants = {v.name: v for v in suite.variants}
    # a variant may cap its seeds and run on some of the tasks only
    assert len(runs) == sum(min(sc.seeds, v.seeds or sc.seeds) * len(v.tasks or sc.tasks) for v in suite.variants) > 0
    assert {r.task for r in runs} == set(sc.tasks)
    assert len({r.directory(Path("o")) for r in runs}) == len(runs)  # one directory per run
    for r in runs:
        frames = round(sc.frames * variants[r.variant].frames_factor)
        assert (r.config.obs, r.config.frames, r.config.eval_every_frames) == (sc.obs, frames, sc.eval_every)
        assert set(r.config.priors) == {"policy", "value", "success"}
    if scale == "paper":  # the paper's setting is pixels (a cpu scale may be too: fac_pixels_cpu)
        assert all(r.config.obs == "pixels" for r in runs)


def test_fig5_needs_its_oracles(tmp_path, monkeypatch):
    """fig5's oracle variant reads reports/oracles/<task>: without it a clean one-line error where
    the bench is about to start its runs (a dry run lists them: specs are resolved only there),
    before any run starts; with it (empty folders are enough to expand; training would load them)
    one oracle per task it runs on."""
    monkeypatch.chdir(tmp_path)
    suite = load_suite("fig5")
    for scale in SCALES:
        with pytest.raises(UsageError) as e:
            execute(expand(suite, scale), tmp_path / "out", workers=1)
        one_line_error(e, "reports/oracles/bin-picking", "not found")  # its first task
        assert list((tmp_path / "out").iterdir()) == []  # nothing written, no run started
    for task in PAPER_TASKS:
        (tmp_path / "reports" / "oracles" / task).mkdir(parents=True)
    for scale in SCALES:
        runs = expand(suite, scale)
        sc = suite.scales[scale]
        oracle = [r for r in runs if r.variant == "oracle value"]
        matched = [r for r in runs if r.variant == "oracle value (learned value's scale)"]
        assert len(runs) == len(sc.tasks) * 10 * sc.seeds
        assert {r.task: str(r.config.priors["value"]) for r in oracle} == \
            {t: f"value=oracle@reports/oracles/{t}" for t in sc.tasks}  # fmt: skip
        assert {r.task: str(r.config.priors["value"]) for r in matched} == \
            {t: f"value=oracle@reports/oracles/matched/{t}" for t in sc.tasks}  # fmt: skip
        learned = [r for r in runs if r.variant.endswith("(learned value)")]
        others = [r for r in runs if r not in oracle + matched + learned]
        assert {str(r.config.priors["value"]) for r in others} == {"value=goal-distance"}  # the suite's [defaults]
        assert {str(r.config.priors["value"]) for r in learned} == {"value=progress"}  # issues 42-43


PRECEDENCE = suite_toml(defaults=("value=goal-distance", "policy=discretized-20"), variants={
    "FAC": "",
    "own policy": 'priors = ["policy=none"]\n',
    "own value": 'priors = ["value=none"]\nalpha = 10.0\n',
    "dense": 'method = "drqv2"\n',
    "success only": 'method = "drqv2-success"\n',
    "paper": 'preset = "paper"\n',
    "paper + q-norm": 'preset = "paper"\ntrain = { q_norm = 2.5 }\nseeds = 1\n',
}, tasks=("drawer-close", "drawer-open"), seeds=2)  # fmt: skip


def priors_of(runs, variant: str) -> dict[str, str]:
    found = {tuple(sorted(r.config.to_dict()["priors"].items())) for r in runs if r.variant == variant}
    assert len(found) == 1, found  # the same for every task and seed
    return dict(found.pop())


def test_priors_precedence(tmp_path):
    """method defaults < suite [defaults] < --prior < the variant's own; baselines keep theirs."""
    path = tmp_path / "p.toml"
    path.write_text(PRECEDENCE)
    suite = load_suite(str(path))
    plain = expand(suite, "cpu")
    assert len(plain) == 2 * 6 * 2 + 2 * 1  # "paper + q-norm" caps its seeds at 1
    assert priors_of(plain, "FAC") == {"policy": "policy=discretized-20",  # suite over method default
                                       "value": "value=goal-distance",  # suite over method default (none)
                                       "success": "success=env"}  # method default: not named anywhere
    over = expand(suite, "cpu", ("policy=discretized-50", "success=noisy-1.7-9.9"))
    assert priors_of(over, "FAC") == {"policy": "policy=discretized-50", "value": "value=goal-distance",
                                      "success": "success=noisy-1.7-9.9"}  # fmt: skip
    assert priors_of(over, "own policy") == {"policy": "policy=none", "value": "value=goal-distance",
                                             "success": "success=noisy-1.7-9.9"}  # fmt: skip
    assert priors_of(over, "own value") == {"policy": "policy=discretized-50", "value": "value=none",
                                            "success": "success=noisy-1.7-9.9"}  # fmt: skip
    for runs in (plain, over):  # neither the suite's defaults nor --prior reach the baselines
        assert priors_of(runs, "dense") == {"policy": "policy=none", "value": "value=none", "success": "success=none"}
        assert priors_of(runs, "success only") == {"policy": "policy=none", "value": "value=none",
                                                   "success": "success=env"}  # fmt: skip
    by = {r.variant: r.config for r in over if r.seed == 1 and r.task == "drawer-open"}
    assert by["own policy"].agent.beta == 0.0 and by["FAC"].agent.beta == 1.0
    assert by["own value"].reward.alpha == 10.0 and by["FAC"].reward.alpha == PRESETS["fac"]["cpu"]["reward"]["alpha"]
    # a variant's preset and train table: the paper's FAC, one switch set
    assert by["paper"].reward.alpha == 100.0 and not by["paper"].agent.prior_gate
    assert by["paper + q-norm"].agent.q_norm == 2.5 and by["paper + q-norm"].reward.alpha == 100.0
    assert by["dense"].reward.source == "dense" and by["success only"].reward.alpha == 1.0
    # the scale's train table reaches every run
    assert {(r.config.num_seed_frames, r.config.batch_size, r.config.agent.hidden_dim) for r in over} == {(250, 32, 32)}


def test_variant_tasks_and_frames_factor(tmp_path):
    """A variant may run on some tasks only, and for a multiple of the scale's (or --frames')
    frames; an unknown task or a factor that is not a positive number is refused in one line."""
    path = tmp_path / "v.toml"
    long = 'method = "drqv2"\ntasks = ["drawer-open"]\nframes_factor = 3\n'
    path.write_text(suite_toml(tasks=("drawer-close", "drawer-open"), variants={"FAC": "", "long": long}))
    suite = load_suite(str(path))
    for frames in (None, 500):
        runs = expand(suite, "cpu", frames=frames)
        budget = frames or FRAMES
        assert sorted((r.variant, r.task, r.config.frames) for r in runs) == [
            ("FAC", "drawer-close", budget), ("FAC", "drawer-open", budget), ("long", "drawer-open", 3 * budget)]
    assert [r.variant for r in expand(suite, "cpu", tasks=("drawer-close",))] == ["FAC"]
    for body, words in (('tasks = ["drawer-opn"]\n', ("drawer-opn", "drawer-open")),
                        ("frames_factor = 0\n", ("frames_factor", "> 0", "0")),
                        ('frames_factor = "3"\n', ("frames_factor", "3"))):  # fmt: skip
        path.write_text(suite_toml(variants={"bad": body}))
        with pytest.raises(UsageError) as e:
            load_suite(str(path))
        one_line_error(e, *words)


def test_task_substitution(tmp_path):
    """`{task}` is replaced in the variant's own priors, the suite's defaults and --prior alike."""
    for where in ("own", "defaults", "user"):
        for task in ("drawer-close", "drawer-open"):
            (tmp_path / where / task).mkdir(parents=True)
    path = tmp_path / "t.toml"
    own = f'priors = ["value=oracle@{tmp_path}/own/{{task}}"]\n'
    path.write_text(suite_toml(defaults=(f"value=oracle@{tmp_path}/defaults/{{task}}",),
                               tasks=("drawer-close", "drawer-open"),
                               variants={"FAC": "", "own": own, "dense": 'method = "drqv2"\n'}))  # fmt: skip
    suite = load_suite(str(path))
    for overrides, fac_source in (((), "defaults"), ((f"value=oracle@{tmp_path}/user/{{task}}",), "user")):
        runs = expand(suite, "cpu", overrides)
        for r in runs:
            source = {"FAC": fac_source, "own": "own"}.get(r.variant)
            expected = f"value=oracle@{tmp_path}/{source}/{r.task}" if source else "value=none"
            assert str(r.config.priors["value"]) == expected, (r.label, r.config.priors)


# the committed benches: each run directory must be found again by the suite it names
COMMITTED = ("fig2", "fig3", "fig5", "fig6", "fac_cpu", "fac_cpu/tuning", "tuning")


def test_committed_runs_keep_their_run_ids():
    """Every run directory committed under reports/ is the directory, with the same run_id, that
    its suite expands to today (`--reuse` finds them; a config change would orphan them)."""
    metas = [p for bench in COMMITTED for p in sorted((ROOT / "reports" / bench).glob("runs/*/*/*/*/run.json"))]
    assert len(metas) > 400
    expanded: dict[str, dict] = {}
    for path in metas:
        meta = json.loads(path.read_text())
        if meta["suite"] not in expanded:
            expanded[meta["suite"]] = {(r.task, r.variant, r.seed): r for r in expand(load_suite(meta["suite"]), "cpu")}
        run = expanded[meta["suite"]][(meta["task"], meta["variant"], meta["seed"])]
        bench = path.parents[5]
        assert (run.run_id, run.directory(bench)) == (meta["run_id"], path.parent), path


@pytest.fixture
def parses(monkeypatch) -> dict[str, int]:
    """How often each spec text is parsed from here on (nested bases are not counted)."""
    import priorzoo.priors.spec as spec_module

    counts: dict[str, int] = {}
    parse_body = spec_module._parse_body

    def counting(kind: str, body: str, text: str):
        if body == text.partition("=")[2].strip():  # the whole spec, not a base inside it
            counts[text] = counts.get(text, 0) + 1
        return parse_body(kind, body, text)

    monkeypatch.setattr(spec_module, "_parse_body", counting)
    return counts


def test_a_spec_is_parsed_once_per_boundary(suites, tmp_path, parses, monkeypatch):
    """A `--prior` is parsed where it enters (expand), however many runs use it; the runs, the
    executor's checks and the trainer carry the parsed spec; a config.json read back parses it
    again (another boundary). A dry run resolves no source: no download, no Hub."""
    from priorzoo import sources
    from priorzoo.bench.executors import run_group
    from priorzoo.bench.run import run_bench
    from priorzoo.config import TrainConfig

    def no_hub(*args, **kwargs):
        raise AssertionError("a dry run must not resolve a Hub source")

    monkeypatch.setattr(sources, "pull", no_hub)
    hub_spec = "value=vip@hf:org/not-cached"
    lines: list[str] = []
    assert run_bench(str(suites["tiny"]), priors=(hub_spec,), seeds=3, dry_run=True, log=lines.append) is None
    assert parses[hub_spec] == 1 and sum(hub_spec in line for line in lines) == 6  # FAC and 'no policy' x 3 seeds

    parses.clear()
    spec = "policy=discretized-50"
    runs = expand(load_suite(str(suites["tiny"])), "cpu", (spec,), frames=250, seeds=2)
    assert parses[spec] == 1
    run = next(r for r in runs if r.variant == "FAC")
    assert run_group([run], tmp_path, threads=1, pins={}) is not None  # a worker: run.json, train, config.json
    assert parses[spec] == 1
    TrainConfig.from_dict(json.loads((run.directory(tmp_path) / "config.json").read_text()))
    assert parses[spec] == 2


def test_runs_group_only_with_runs_that_resume_from_the_same_point(suites, tmp_path):
    """A run stopped right after its first evaluation has a checkpoint at frame 0 that a run with
    none is not at (one evaluation done): the bench groups the others and trains it alone, where
    one group of all three would refuse to start. A dry run says which runs resume."""
    from priorzoo.bench.executors import group_runs
    from priorzoo.bench.run import run_bench
    from priorzoo.trainer import train_group

    runs = [r for r in expand(load_suite(str(suites["tiny"])), "cpu", frames=500, seeds=3) if r.variant == "FAC"]
    dirs = [r.directory(tmp_path) for r in runs]
    with pytest.raises(KeyboardInterrupt):
        train_group([runs[0].config], dirs[:1], progress=False, stop=lambda: True)
    assert (dirs[0] / "eval.csv").read_text().splitlines()[1].startswith("0,")  # only the frame-0 evaluation
    assert len((dirs[0] / "eval.csv").read_text().splitlines()) == 2
    assert [[r.seed for r in g] for g in group_runs(runs, tmp_path, size=3)] == [[1], [2, 3]]
    with pytest.raises(UsageError, match="frame 0 after 1 evaluation"):
        train_group([r.config for r in runs], dirs, progress=False)
    lines: list[str] = []
    run_bench(str(suites["tiny"]), tmp_path, scale="cpu", frames=500, seeds=3, variants=("FAC",), dry_run=True,
              log=lines.append)  # fmt: skip
    assert [listed_status(line) for line in lines[1:4]] == ["resumes at 0", "new", "new"], lines
    assert lines[-1] == f"in {tmp_path}: 0 finished, 1 to resume, 2 new"


def test_a_dry_run_lists_the_finished_runs(suites, reference):
    from priorzoo.bench.run import run_bench

    lines: list[str] = []
    run_bench(str(suites["tiny"]), reference, scale="cpu", dry_run=True, log=lines.append)
    assert [listed_status(line) for line in lines[1:4]] == ["finished"] * 3 and len(lines) == 5, lines
    assert lines[-1] == f"in {reference}: 3 finished, 0 to resume, 0 new"


def test_a_dry_run_lines_up_its_status_column_under_labels_longer_than_60(tmp_path):
    from priorzoo.bench.run import run_bench

    lines: list[str] = []
    run_bench("fig5", tmp_path, tasks=("bin-picking", "button-press-topdown"), seeds=1, dry_run=True,
              variants=("oracle value (learned value's scale)",), log=lines.append)  # fmt: skip
    assert len(lines[2].split(" new ")[0].strip()) > 60, lines  # button-press-topdown's label
    assert len({line.index(" new ") for line in lines[1:3]}) == 1, lines


@pytest.mark.parametrize("dry_run", [True, False])
def test_a_selection_without_runs_is_refused_naming_the_tasks_its_variants_run_on(tmp_path, dry_run):
    from priorzoo.bench.run import run_bench

    out = tmp_path / "out"
    with pytest.raises(UsageError, match=r"no run on drawer-close: 'DrQ-v2 \(dense reward\) 3x frames' runs only on "
                                         r"bin-picking, door-open, hammer$"):  # fmt: skip
        run_bench("fig2", out, tasks=("drawer-close",), variants=("DrQ-v2 (dense reward) 3x frames",), dry_run=dry_run)
    assert not out.exists()  # the bench made nothing (it used to make OUT, then fail on an empty results file)


def test_a_dry_run_with_a_hub_source_not_cached_works_offline(tmp_path):
    """`priorzoo bench --prior value=vip@hf:org/not-cached --dry-run` lists the runs: nothing is
    downloaded (or could be: HF_HUB_OFFLINE), the Hugging Face cache is not even created."""
    cache = tmp_path / "hf"
    res = run_cli("bench", "--prior", "value=vip@hf:org/not-cached", "--dry-run",
                  env={"HF_HUB_OFFLINE": "1", "HF_HOME": str(cache)})  # fmt: skip
    assert res.returncode == 0, res.stderr
    runs = [line for line in res.stdout.splitlines() if line.startswith("  fac/")]
    assert len(runs) == len(expand(load_suite("fac"), "cpu")) > 0
    assert all("value=vip@hf:org/not-cached" in line for line in runs), res.stdout
    assert not cache.exists()


def test_run_id_stable(suites, reference):
    """The run ids of a fresh process are those the bench (another process) used; --frames and
    --prior overrides a variant does not take keep them, any other config change does not."""
    suite = load_suite(str(suites["tiny"]))
    runs = expand(suite, "cpu")
    for r in runs:
        assert r.directory(reference).is_dir(), r.directory(reference)
        assert json.loads((r.directory(reference) / "run.json").read_text())["run_id"] == r.run_id
    longer = expand(suite, "cpu", frames=5000)
    assert [r.config.frames for r in longer] == [5000] * 3
    assert [r.run_id for r in longer] == [r.run_id for r in runs]
    other = {r.variant: r.run_id for r in expand(suite, "cpu", ("policy=discretized-50",))}
    ids = {r.variant: r.run_id for r in runs}
    assert other["FAC"] != ids["FAC"]
    assert other["no policy prior"] == ids["no policy prior"] and other["DrQ-v2 (dense)"] == ids["DrQ-v2 (dense)"]
    assert len(set(ids.values())) == 3
    assert expand(suite, "cpu", seeds=2)[1].run_id != runs[0].run_id  # seed 2


def test_reuse_copies_the_same_configuration_from_another_bench(reference, tmp_path):
    """A second suite holding the same configurations (`--reuse` the first bench): nothing trains,
    each run is the first bench's cut at this bench's frames, labelled with this suite, and a
    configuration the first bench lacks (another --prior) is trained, not copied."""
    path = tmp_path / "other.toml"
    path.write_text(suite_toml("other"))
    out = tmp_path / "bench"
    res = run_cli("bench", str(path), "--out", str(out), "--scale", "cpu", "--frames", str(EVAL_EVERY),
                  "--reuse", str(reference.parent), "--dry-run", "--workers", "1")  # fmt: skip
    assert res.returncode == 0 and not out.exists(), res.stderr[-2000:]  # a dry run copies nothing
    res = run_cli("bench", str(path), "--out", str(out), "--scale", "cpu", "--frames", str(EVAL_EVERY),
                  "--reuse", str(reference.parent), "--workers", "1", "--video-every", "0")  # fmt: skip
    assert res.returncode == 0 and "3 runs, 3 already finished, 0 to run" in res.stdout, res.stdout + res.stderr[-2000:]
    table, source = read_results(out / "results.csv"), read_results(reference / "results.csv")
    assert (table.suite == "other").all() and sorted(table.frame.unique()) == [0, EVAL_EVERY]
    pd.testing.assert_frame_equal(table.drop(columns="suite"),
                                  source[source.frame <= EVAL_EVERY].drop(columns="suite").reset_index(drop=True))  # fmt: skip
    for run in expand(load_suite(str(path)), "cpu", frames=EVAL_EVERY):
        d = run.directory(out)
        assert json.loads((d / "config.json").read_text())["frames"] == EVAL_EVERY
        assert pd.read_csv(d / "train.csv").frame.max() <= EVAL_EVERY and not (d / CHECKPOINT).exists()
        meta = json.loads((d / "run.json").read_text())
        assert (meta["suite"], meta["run_id"]) == ("other", run.run_id) and "seed1" in meta["copied_from"]
    # frames between two evaluations: a run stops at the first evaluation past them, and so does the copy
    later = expand(load_suite(str(path)), "cpu", frames=EVAL_EVERY + 1)
    assert reuse_finished(later, tmp_path / "b1", [reference], log=lambda _: None) == len(later)
    assert all(is_finished(r, r.directory(tmp_path / "b1")) for r in later)
    assert {last_eval_frame(r.directory(tmp_path / "b1")) for r in later} == {2 * EVAL_EVERY}
    # the same configuration found first at fewer frames (this bench's copies) does not hide a longer one
    assert reuse_finished(later, tmp_path / "b4", [out, reference], log=lambda _: None) == len(later)
    assert {last_eval_frame(r.directory(tmp_path / "b4")) for r in later} == {2 * EVAL_EVERY}
    # runs stopped short of the new frames are extended by the copy, unless a checkpoint resumes them
    (later[0].directory(out) / CHECKPOINT).write_bytes(b"")
    assert reuse_finished(later, out, [reference], log=lambda _: None) == len(later) - 1
    assert [last_eval_frame(r.directory(out)) for r in later] == [EVAL_EVERY] + [2 * EVAL_EVERY] * (len(later) - 1)
    res = run_cli("bench", str(path), "--out", str(tmp_path / "b2"), "--scale", "cpu", "--frames", str(EVAL_EVERY),
                  "--reuse", str(reference.parent), "--variants", "FAC", "--prior", "policy=discretized-50",
                  "--workers", "1", "--video-every", "0")  # fmt: skip
    assert res.returncode == 0 and "1 runs, 0 already finished, 1 to run" in res.stdout, res.stdout
    res = run_cli("bench", str(path), "--out", str(tmp_path / "b3"), "--reuse", str(tmp_path / "nowhere"))
    assert_cli_usage_error(res, "--reuse", "nowhere", "not a directory")
    assert not (tmp_path / "b3").exists()


def test_reuse_continues_a_shorter_finished_run_from_its_checkpoint(reference, suites, tmp_path):
    """Asked for more frames than a finished run of the same configuration holds (Fig. 2's 300k
    DrQ-v2 beside its 100k one), --reuse copies that run with its checkpoint and replay and the
    bench trains on from where it stopped: the results of a bench trained to those frames in one
    go, its first frames not trained again."""
    frames, only = str(FRAMES + EVAL_EVERY), ("--variants", "DrQ-v2 (dense)")
    one_go, continued = tmp_path / "one-go", tmp_path / "continued"
    (run,) = expand(load_suite(str(suites["tiny"])), "cpu", frames=int(frames), variants=("DrQ-v2 (dense)",))
    # copied, not trained on yet (a bench stopped then): a run in progress, to `--finished` as to the bench
    assert reuse_finished([run], tmp_path / "copied", [reference], log=lambda _: None) == 0
    table = collect(tmp_path / "copied", [run])
    assert table.frame.max() == FRAMES
    with pytest.raises(UsageError, match="no run under"):
        finished_rows(table, tmp_path / "copied")
    res = run_cli(*bench_args(suites["tiny"], one_go, "--frames", frames, *only), timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    res = run_cli(*bench_args(suites["tiny"], continued, "--frames", frames, *only, "--reuse", str(reference)),
                  timeout=300)  # fmt: skip
    assert res.returncode == 0 and "copied to continue" in res.stdout, res.stdout + res.stderr[-2000:]
    pd.testing.assert_frame_equal(comparable(read_results(continued / "results.csv")),
                                  comparable(read_results(one_go / "results.csv")))  # fmt: skip
    # the first frames were not trained again: their episodes' rows are the source's, fps included
    source_rows, rows = (pd.read_csv(run.directory(d) / "train.csv") for d in (reference, continued))
    pd.testing.assert_frame_equal(rows[rows.frame <= FRAMES], source_rows)
    assert len(rows) > len(source_rows)
    meta = json.loads((run.directory(continued) / "run.json").read_text())
    assert meta["continued_from"] == str(run.directory(reference))
    assert json.loads((run.directory(reference) / "config.json").read_text())["frames"] == FRAMES  # source untouched


def test_drop_replay_deletes_a_finished_runs_replay_and_then_nothing_continues_it(reference, suites, tmp_path):
    """--drop-replay: once a run has finished its replay/ is gone, its results are those of a bench
    that keeps it, and its checkpoint stays. Asked for more frames, the run cannot continue from
    that checkpoint: --reuse trains it from the start instead of copying it to continue, and in its
    own bench the run fails with one line saying why, its directory as it was."""
    only, more = ("--variants", "DrQ-v2 (dense)"), ("--frames", str(FRAMES + EVAL_EVERY))
    dropped = tmp_path / "dropped"
    res = run_cli(*bench_args(suites["tiny"], dropped, *only, "--drop-replay"), timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    (run,) = expand(load_suite(str(suites["tiny"])), "cpu", variants=("DrQ-v2 (dense)",))
    directory = run.directory(dropped)
    assert not (directory / REPLAY).exists() and (directory / CHECKPOINT).is_file()
    assert any(run.directory(reference).glob(f"{REPLAY}/*.npz"))  # kept without the flag
    kept = comparable(read_results(reference / "results.csv"))
    pd.testing.assert_frame_equal(comparable(read_results(dropped / "results.csv")),
                                  kept[kept.variant == "DrQ-v2 (dense)"].reset_index(drop=True))  # fmt: skip
    res = run_cli(*bench_args(suites["tiny"], tmp_path / "fresh", *only, *more, "--reuse", str(dropped)), timeout=300)
    assert res.returncode == 0 and "not continued: its replay/ was dropped" in res.stdout, res.stdout + res.stderr[-2000:]
    assert "copied to continue" not in res.stdout
    assert last_eval_frame(run.directory(tmp_path / "fresh")) == FRAMES + EVAL_EVERY
    res = run_cli(*bench_args(suites["tiny"], dropped, *only, *more), timeout=300)
    assert res.returncode == 2 and "replay/ is gone" in res.stdout and "train it again" in res.stdout, \
        res.stdout + res.stderr[-2000:]  # fmt: skip
    assert json.loads((directory / "config.json").read_text())["frames"] == FRAMES  # still reads as finished


def test_a_full_disk_stops_the_bench_in_one_line_and_a_rerun_with_space_resumes(reference, suites, tmp_path):
    """A bench whose disk fills (a 96 KiB tmpfs: the first run's checkpoint does not fit) stops
    there: one line saying so, exit code 1, the next group not started (it would only fail the same
    way). With space again, the same command trains both runs to the uninterrupted bench's results."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(disk)], capture_output=True).returncode:
        pytest.skip("mounting a small tmpfs needs root")
    try:
        out = disk / "bench"
        args = ["bench", str(suites["tiny2"]), "--out", str(out), "--workers", "1", "--scale", "cpu"]
        res = run_cli(*args, timeout=300)
        assert res.returncode == 1, res.stdout + res.stderr[-2000:]
        (line,) = res.stderr.strip().splitlines()
        assert line.startswith(f"error: no space left on the device writing '{out}"), line
        assert "[1/2] tiny/drawer-close/FAC/seed1: FAILED (OSError: [Errno 28]" in res.stdout, res.stdout
        assert "[2/2]" not in res.stdout, res.stdout
        (second,) = expand(load_suite(str(suites["tiny2"])), "cpu", variants=("no policy prior",))
        assert not second.directory(out).exists()
        subprocess.run(["mount", "-o", "remount,size=64m", str(disk)], check=True)
        res = run_cli(*args, timeout=300)
        assert res.returncode == 0, res.stdout + res.stderr[-2000:]
        kept = comparable(read_results(reference / "results.csv"))
        pd.testing.assert_frame_equal(comparable(read_results(out / "results.csv")),
                                      kept[kept.variant != "DrQ-v2 (dense)"].reset_index(drop=True))  # fmt: skip
    finally:
        subprocess.run(["umount", str(disk)], check=True)


def test_a_run_trained_with_other_checkpoint_weights_is_neither_resumed_nor_reused(tmp_path):
    """A checkpoint retrained in place behind a spec leaves the run's configuration (and run_id)
    unchanged: run.json records its weights, a bench refuses to continue the run with others (and
    says so of a finished one), and --reuse does not copy it (nor a run that records none: trained before they were recorded)."""
    from safetensors.torch import load_file, save_file

    from priorzoo.bench.store import write_run_meta

    ckpt = tmp_path / "vip"
    shutil.copytree(ROOT / "priorzoo" / "shipped" / "vip-indomain-cpu", ckpt)
    path = tmp_path / "ck.toml"
    path.write_text(suite_toml("ck", variants={"FAC": ""}, defaults=("policy=discretized", f"value=vip-indomain@{ckpt}")))
    run = expand(load_suite(str(path)), "cpu")[0]
    source = run.directory(tmp_path / "a")
    write_run_meta(run, source, {})
    (source / "config.json").write_text(run.config.dumps())  # a finished run, as far as a bench reads it
    rows = {"frame": [0, FRAMES], "step": [0, FRAMES // 2], "episode": [0, 2], "success_rate": [0.0, 0.5],
            "return": [0.0, 1.0], "wall_time": [0.0, 1.0]}  # fmt: skip
    for name in ("eval.csv", "train.csv"):
        pd.DataFrame(rows).to_csv(source / name, index=False)
    assert set(json.loads((source / "run.json").read_text())["weights"]) == {"value"}
    assert reuse_finished([run], tmp_path / "b", [tmp_path / "a"], log=lambda _: None) == 1
    weights = load_file(str(ckpt / "model.safetensors"))
    first = sorted(weights)[0]
    save_file({**weights, first: weights[first] * 2}, str(ckpt / "model.safetensors"))
    logs: list[str] = []
    assert reuse_finished([run], tmp_path / "c", [tmp_path / "a"], log=logs.append) == 0
    assert "not reused: its value prior's checkpoint has changed since it was trained" in logs[0], logs
    assert execute([run], tmp_path / "a", workers=1, log=logs.append) == 0  # nothing to train, and it says why
    assert any("finished, but its value prior's checkpoint has changed" in line for line in logs), logs
    before = (source / "run.json").read_text()
    with pytest.raises(UsageError) as e:
        write_run_meta(run, source, {})
    one_line_error(e, str(source), "value prior's checkpoint has changed", "model.safetensors sha256")
    assert (source / "run.json").read_text() == before  # what it was trained with stays recorded
    meta = json.loads(before)
    del meta["weights"]
    (source / "run.json").write_text(json.dumps(meta))
    assert reuse_finished([run], tmp_path / "d", [tmp_path / "a"], log=logs.append) == 0
    assert "does not record its checkpoints' weights" in logs[-1]

def test_the_reproduction_script_names_real_suites_and_options():
    """Each bench of scripts/reproduce.sh parses and expands: a dry run of it lists its runs."""
    script = (ROOT / "scripts" / "reproduce.sh").read_text().splitlines()
    benches = [shlex.split(line.replace('"$workers"', "2"))[1:] for line in script if line.startswith("pz bench ")]
    assert len(benches) >= 6
    for args in benches:
        res = run_cli(*args, "--dry-run")
        assert res.returncode == 0 and " runs -> reports/" in res.stdout, (args, res.stdout[-500:], res.stderr[-1000:])


def test_unknown_names_are_one_line_errors(suites):
    with pytest.raises(UsageError) as e:
        load_suite("fig33")
    one_line_error(e, "unknown suite 'fig33'", "did you mean 'fig3'", ", ".join(available_suites()[:3]))
    with pytest.raises(UsageError) as e:
        load_suite("/no/such/suite.toml")
    one_line_error(e, "/no/such/suite.toml", f"accepted: {available_suites()[0]}", "fac")
    suite = load_suite(str(suites["tiny"]))
    with pytest.raises(UsageError) as e:
        expand(suite, "papr")
    one_line_error(e, "scale", "'papr'", "did you mean 'paper'", "cpu, paper")
    with pytest.raises(UsageError) as e:
        expand(suite, "cpu", tasks=("drawer-clos",))
    one_line_error(e, "task 'drawer-clos'", "did you mean 'drawer-close'")


FIGURE = '[[figures]]\nname = "{}"\nvariants = [{}]\n'


def test_suite_mistakes(tmp_path):
    """Mistakes in a suite file or the bench's options: one line each, no traceback."""
    cases = {
        "typo in train": (suite_toml(train="num_seed_frame = 250\n"), "did you mean 'num_seed_frames'"),
        "frames in train": (suite_toml(train="frames = 250\n"), "unknown train setting 'frames' in suite"),
        "variant twice": (suite_toml(variants={"FAC": "", "fac": 'priors = ["policy=none"]\n'}), "'FAC' and 'fac'"),
        "comma in a variant": (suite_toml(variants={"FAC, mine": ""}), "'FAC, mine' has a comma"),
        "bad toml": ("name = [", "not valid TOML"),
        "unknown scale": (suite_toml().replace("[scales.paper", "[scales.gpu"), "unknown scale 'gpu' in suite"),
        "bad key": (suite_toml(variants={"FAC": 'prior = ["policy=none"]\n'}), "malformed"),
        "bad method": (suite_toml(variants={"FAC": 'method = "drqv3"\n'}), "did you mean 'drqv2'"),
        "figure of no variant": (suite_toml() + FIGURE.format("mine", '"FAC", "no polcy"'),
                                 "unknown variant 'no polcy' in suite 'tiny' ([[figures]] 'mine')"),
        "figure twice": (suite_toml() + FIGURE.format("Mine", '"FAC"') + FIGURE.format("mine", '"FAC"'),
                         "two [[figures]] named alike: 'Mine' and 'mine'"),
    }
    for name, (text, words) in cases.items():
        path = tmp_path / f"{name.replace(' ', '-')}.toml"
        path.write_text(text)
        with pytest.raises(UsageError) as e:
            expand(load_suite(str(path)), "cpu")
        one_line_error(e, words)
    suite = load_suite("fig3")
    for kwargs, words in (({"overrides": ("policy=expert", "policy=none")}, "twice"),
                          ({"overrides": ("polcy=expert",)}, "did you mean 'policy'"),
                          ({"frames": 0}, "--frames 0 is out of range"), ({"seeds": 0}, "--seeds"),
                          ({"variants": ("fac",)}, "unknown variant 'fac' of suite 'fig3' (did you mean 'FAC'?)")):  # fmt: skip
        with pytest.raises(UsageError) as e:
            expand(suite, "cpu", **kwargs)
        one_line_error(e, words)
    runs = expand(suite, "cpu", tasks=("drawer-open", "drawer-open", "door-open"))  # a task named twice runs once
    assert len(runs) == len({r.label for r in runs}) == 2 * len(suite.variants) * suite.scales["cpu"].seeds


def test_bench_cli_usage_error():
    res = run_cli("bench", "fig33", "--dry-run", timeout=120)
    assert_cli_usage_error(res, "unknown suite 'fig33'", "did you mean 'fig3'")


# ---------------------------------------------------------------------------------- the store


def test_collect_builds_the_tidy_table(suites, reference):
    table = read_results(reference / "results.csv")
    assert list(table.columns) == RESULT_COLUMNS
    pd.testing.assert_frame_equal(table, collect(reference).astype({"run_id": str}), check_dtype=False)
    runs = expand(load_suite(str(suites["tiny"])), "cpu")
    assert len(table) == len(runs) * len(EVAL_FRAMES)
    assert not table.duplicated(["run_id", "frame"]).any()
    for r in runs:
        d = r.directory(reference)
        ev = pd.read_csv(d / "eval.csv")
        cfg = json.loads((d / "config.json").read_text())
        rows = table[table.run_id == r.run_id].reset_index(drop=True)
        assert rows.frame.tolist() == ev.frame.tolist() == EVAL_FRAMES
        for col in ("success_rate", "return", "wall_time"):
            assert rows[col].tolist() == pytest.approx(ev[col].tolist()), col
        assert set(rows.suite) == {"tiny"} and set(rows.task) == {"drawer-close"}
        assert set(rows.variant) == {r.variant} and set(rows.seed) == {1}
        assert set(rows.obs) == {"state"} == {cfg["obs"]}
        method, policy, value, success = EXPECTED[r.variant]
        assert (set(rows.method), set(rows.policy), set(rows.value), set(rows.success)) == \
            ({method}, {policy}, {value}, {success})  # fmt: skip
        assert set(rows.sources) == {"{}"}  # no checkpoint-backed prior
        assert d.name == f"seed1-{r.run_id}"
    assert (reference / "report" / "README.md").is_file()


def test_plain_output_when_not_a_terminal(suites, reference):
    """Piped stdout (CI logs): whole lines only, no terminal control codes; one line per
    evaluation of every run, in the order they happened, and one as each run finishes."""
    text = (reference.parent / "stdout.txt").read_text()
    assert "\x1b" not in text and "\r" not in text
    lines = text.splitlines()
    for r in expand(load_suite(str(suites["tiny"])), "cpu"):
        evals = [line for line in lines if line.startswith(f"[{r.label}] frame ")]
        assert [int(re.search(r"frame (\d+)/", line).group(1)) for line in evals] == EVAL_FRAMES, lines
        assert all(re.fullmatch(rf"\[{re.escape(r.label)}\] frame \d+/{FRAMES}  success \d+%  return -?[\d.]+", line)
                   for line in evals), evals  # fmt: skip
        done = [i for i, line in enumerate(lines) if re.match(rf"\[\d/3\] {re.escape(r.label)}: success", line)]
        assert len(done) == 1 and done[0] > lines.index(evals[-1]), lines
    assert f"curves: tensorboard --logdir {reference}" in lines


def test_every_run_directory_holds_a_video_per_evaluation(suites, reference, render_env):
    from priorzoo.rundir import episode_seed
    from priorzoo.tracking.video import SCALE, read_video

    for r in expand(load_suite(str(suites["tiny"])), "cpu"):
        videos = r.directory(reference) / "videos"
        assert sorted(p.name for p in videos.iterdir()) == sorted(f"frame_{f}.mp4" for f in EVAL_FRAMES)
    frames = read_video(videos / f"frame_{FRAMES}.mp4")
    assert frames.shape == (64, 84 * SCALE, 84 * SCALE, 3)  # drawer-close: 63 agent steps + the reset frame
    want = render_env.reset(episode_seed(1, 1, 0)).frame.transpose(1, 2, 0).astype(float)  # eval episode 0
    got = frames[0, ::SCALE, ::SCALE].astype(float)
    err, flipped = np.abs(got[:78] - want[:78]).mean(), np.abs(got[:78] - want[::-1][:78]).mean()
    assert err < 6 and flipped > 4 * err, (err, flipped)  # the same picture, upright


def test_report_shows_stills_linking_the_videos(suites, reference):
    report = reference / "report"
    readme = (report / "README.md").read_text()
    assert "## Evaluation videos" in readme
    for r in expand(load_suite(str(suites["tiny"])), "cpu"):
        for frame in (0, FRAMES):  # the first and the last evaluation
            m = re.search(rf"\[!\[[^]]*\]\((stills/[^)]*frame{frame}\.png)\)\]\(([^)]*)\)", readme.split(r.variant + " (seed 1)")[1])
            assert m, (r.variant, frame)
            png, link = report / m.group(1), (report / m.group(2)).resolve()
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size < 100_000
            assert link == (r.directory(reference) / "videos" / f"frame_{frame}.mp4").resolve()


def test_report_page_has_the_tables_figures_and_videos(suites, reference):
    """report/index.html: the README's sections as a web page, the curves as an image, the tables
    as tables, and the first and last evaluation video of each variant as <video> elements whose
    sources are the run directories' MP4s."""
    report = reference / "report"
    page = (report / "index.html").read_text()
    assert page.startswith("<!DOCTYPE html>") and '<img alt="Success-rate curves" src="curves.png"' in page
    for section in ("Success-rate curves", "Evaluation videos", "Frames to threshold", "Final success per task",
                    "Aggregates across tasks", "Probability of improvement"):  # fmt: skip
        assert f"<h2>{section}</h2>" in page, section
    assert page.count("<table>") >= 5 and "|---" not in page  # tables rendered, not left as Markdown
    sources = re.findall(r'<video src="([^"]+)" autoplay muted loop playsinline controls></video>', page)
    want = [(r.directory(reference) / "videos" / f"frame_{f}.mp4").resolve()
            for r in expand(load_suite(str(suites["tiny"])), "cpu") for f in (0, FRAMES)]  # fmt: skip
    assert sorted((report / s).resolve() for s in sources) == sorted(want)


BROWSERS = ("chromium-headless-shell", "chromium", "chromium-browser", "google-chrome")
# Loaded by headless Chromium beside the report (same origin): plays every <video> of the report
# page and writes what each reports once it has played half a second, failed, or given up.
PLAYER = b"""<!DOCTYPE html><html><body><pre id="out">pending</pre><script>
const page = document.createElement("iframe");
page.src = "/report/index.html";
document.body.appendChild(page);
page.onload = async () => {
  const videos = [...page.contentDocument.querySelectorAll("video")];
  const states = await Promise.all(videos.map(v => new Promise(done => {
    const report = () => done({src: v.getAttribute("src"), duration: v.duration, readyState: v.readyState,
                               currentTime: v.currentTime, width: v.videoWidth, error: v.error && v.error.code});
    v.addEventListener("error", report);
    v.addEventListener("timeupdate", () => { if (v.currentTime > 0.5) report(); });
    v.play().catch(() => {});
    setTimeout(report, 20000);
  })));
  document.getElementById("out").textContent = "STATES" + JSON.stringify(states) + "END";
};
</script></body></html>"""


def browser_states(root: Path) -> list[dict]:
    """What headless Chromium reports of each video of root/report/index.html, served over HTTP."""
    import functools
    import http.server
    import threading

    browser = next(b for b in map(shutil.which, BROWSERS) if b)

    class Handler(http.server.SimpleHTTPRequestHandler):
        def do_GET(self):
            if self.path != "/player.html":
                return super().do_GET()
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(PLAYER)))
            self.end_headers()
            self.wfile.write(PLAYER)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Handler, directory=str(root)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        res = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--mute-audio",
                              "--autoplay-policy=no-user-gesture-required", "--virtual-time-budget=60000", "--dump-dom",
                              f"http://127.0.0.1:{server.server_address[1]}/player.html"],
                             capture_output=True, text=True, timeout=180)  # fmt: skip
    finally:
        server.shutdown()
    m = re.search(r"STATES(.*)END", res.stdout)
    assert m, res.stdout[-2000:] + res.stderr[-2000:]
    return json.loads(m.group(1))


@pytest.mark.skipif(not any(map(shutil.which, BROWSERS)), reason="no headless Chromium (apt-get install chromium-headless-shell)")
def test_report_videos_load_and_play_in_a_browser(reference, tmp_path):
    """In headless Chromium every video of the report page loads (readyState 4: enough data to
    play through), has the episode's duration (64 frames at 20/s) and plays; the same page with one
    video re-encoded as MPEG-4 Part 2 (what OpenCV writes) shows that one failing."""
    states = browser_states(reference)
    assert len(states) == 6 and all(s["error"] is None and s["readyState"] == 4 and s["width"] == 84 * 2
                                    and s["duration"] == pytest.approx(3.2) and s["currentTime"] > 0.5
                                    for s in states), states  # fmt: skip
    from priorzoo.tracking.video import encode, read_video

    copy = tmp_path / "bench"
    shutil.copytree(reference, copy, ignore=shutil.ignore_patterns("replay", "tb", "*.pt"))
    mpeg4 = copy / "report" / states[0]["src"]
    encode(mpeg4, read_video(mpeg4), 20, "mpeg4")
    states = browser_states(copy)
    assert [s["error"] is not None or s["readyState"] == 0 for s in states] == [True] + [False] * 5, states


def test_a_render_keeps_only_the_stills_it_links(reference, tmp_path):
    """A still of a run the report no longer shows (e.g. a run in progress, left out by a later
    --finished render) does not stay behind in stills/ to be committed with the report."""
    out = tmp_path / "report"
    write_bench_report(reference, out=out)
    stale = out / "stills" / "tiny-drawer-close-fac-seed9-frame0.png"
    shutil.copy(next((out / "stills").glob("*.png")), stale)
    readme = write_bench_report(reference, out=out).read_text()
    linked = set(re.findall(r"\]\(stills/([^)]+\.png)\)", readme))
    assert not stale.exists() and linked == {p.name for p in (out / "stills").iterdir()} and len(linked) == 6


def test_tensorboard_shows_the_bench_runs_side_by_side(suites, reference):
    """`tensorboard --logdir OUT`: one event folder per run, named by its suite/task/variant/seed path."""
    from tensorboard.backend.event_processing import plugin_event_multiplexer

    mux = plugin_event_multiplexer.EventMultiplexer()
    mux.AddRunsFromDirectory(str(reference))
    mux.Reload()
    runs = expand(load_suite(str(suites["tiny"])), "cpu")
    assert sorted(mux.Runs()) == sorted(str(r.directory(reference).relative_to(reference) / "tb") for r in runs)
    for r in runs:
        name = str(r.directory(reference).relative_to(reference) / "tb")
        points = [(e.step, e.tensor_proto.float_val[0]) for e in mux.Tensors(name, "eval/success_rate")]
        ev = pd.read_csv(r.directory(reference) / "eval.csv")
        assert points == [(f, pytest.approx(s)) for f, s in zip(ev.frame, ev.success_rate)], name


def test_wandb_groups_seeds_of_a_task_and_variant(suites):
    a, b = (expand(load_suite(str(suites["tiny"])), "cpu", seeds=2)[i] for i in (0, 3))  # FAC, seeds 1 and 2
    ta, tb = run_tracking(a, ("wandb",)), run_tracking(b, ("wandb",))
    assert ta.group == tb.group == "tiny/drawer-close/FAC" and ta.job_type == "FAC"
    assert (ta.name, tb.name) == (a.label, b.label) and ta.tags == ("tiny", "drawer-close", "FAC", "seed1")
    assert ta.loggers == ("wandb",) and ta.quiet


def test_monitor_table_and_lines(suites, tmp_path):
    """The monitor reads progress from run directories: queued until a directory changes, frames
    from the episode files, success from eval.csv; its table has one row per task and variant."""
    from rich.console import Console

    runs = expand(load_suite(str(suites["tiny"])), "cpu", seeds=2)
    now = [100.0]
    lines = []
    monitor = BenchMonitor(runs, tmp_path, live=False, log=lines.append, clock=lambda: now[0])
    a = runs[0].directory(tmp_path)
    (a / "replay").mkdir(parents=True)
    (a / "eval.csv").write_text("frame,step,episode,success_rate,return,wall_time\n0,0,0,0.0,1.5,0.0\n")
    monitor.poll()
    for i in range(4):  # four episodes of 125 frames, 10 s later
        (a / "replay" / f"{i:07d}.npz").write_bytes(b"")
    with open(a / "eval.csv", "a") as f:
        f.write("500,252,4,0.5,20.0,3.0\n")
    now[0] += 10
    monitor.poll()
    assert lines == [f"[{runs[0].label}] frame 0/{FRAMES}  success 0%  return 1.5",
                     f"[{runs[0].label}] frame 500/{FRAMES}  success 50%  return 20.0"]  # fmt: skip
    rows = {(r["task"], r["variant"]): r for r in monitor.rows()}
    fac = rows[("drawer-close", "FAC")]
    assert (fac["done"], fac["running"], fac["queued"], fac["success"]) == (0, 1, 1, 0.5)
    assert fac["fps"] == pytest.approx(50.0) and fac["eta"] is None  # 500 frames in 10 s; a seed still queued
    assert rows[("drawer-close", "DrQ-v2 (dense)")]["queued"] == 2
    assert monitor.eta() == pytest.approx((6 * FRAMES - 500) / 50.0)
    monitor.finished(runs[0], ok=True)
    console = Console(record=True, width=120)
    console.print(monitor.table())
    text = console.export_text()
    assert "1/6 runs done, 0 running, 5 queued" in text and "no policy prior" in text and "50%" in text


def test_monitor_does_not_repeat_evaluations_already_on_disk(suites, tmp_path):
    """A resumed or continued run's earlier evaluations were reported by the bench that made them:
    only the ones after them are printed, while the table shows the last one at once."""
    runs = expand(load_suite(str(suites["tiny"])), "cpu")
    a = runs[0].directory(tmp_path)
    a.mkdir(parents=True)
    header = "frame,step,episode,success_rate,return,wall_time\n"
    (a / "eval.csv").write_text(header + "0,0,0,0.0,1.5,0.0\n500,252,4,0.5,20.0,3.0\n")
    lines = []
    monitor = BenchMonitor(runs, tmp_path, live=False, log=lines.append)
    assert monitor.views[runs[0].label].success == 0.5
    monitor.poll()
    assert lines == []
    with open(a / "eval.csv", "a") as f:
        f.write("1000,504,8,1.0,30.0,6.0\n")
    monitor.poll()
    assert lines == [f"[{runs[0].label}] frame 1000/{FRAMES}  success 100%  return 30.0"]


def test_policy_priors_used_are_measured_alone(reference):
    """The figure's dashed lines: every policy prior a run used (here FAC's), executed alone."""
    lines = pd.read_csv(reference / "prior_lines.csv")
    assert set(zip(lines.spec, lines.task)) == {("policy=discretized", "drawer-close")}
    assert lines.episodes.tolist() == [20] and 0.0 <= lines.success_rate.iloc[0] <= 1.0


def test_rerun_of_a_finished_bench_runs_nothing(suites, reference):
    runs = expand(load_suite(str(suites["tiny"])), "cpu")
    assert all(is_finished(r, r.directory(reference)) for r in runs)
    files = sorted(p for p in (reference / "runs").rglob("*") if p.is_file())
    stamps = {p: p.stat().st_mtime_ns for p in files}
    before = (reference / "results.csv").read_text()
    log = []
    assert execute(runs, reference, workers=2, log=log.append) == 0
    assert len(log) == 1 and "3 runs, 3 already finished, 0 to run" in log[0], log
    assert {p: p.stat().st_mtime_ns for p in files} == stamps  # no run directory was touched
    assert sorted(p for p in (reference / "runs").rglob("*") if p.is_file()) == files
    assert (reference / "results.csv").read_text() == before


def test_results_leave_out_superseded_configs(suites, reference, tmp_path):
    """A bench re-run with another configuration of a run (e.g. another --prior) keeps the old
    directory on disk, but results.csv (and the report) must show the current one only."""
    out = tmp_path / "out"
    shutil.copytree(reference / "runs", out / "runs")
    runs = expand(load_suite(str(suites["tiny"])), "cpu")
    fac = next(r for r in runs if r.variant == "FAC").directory(out)
    stale = fac.with_name("seed1-0a0b0c0d0e")
    shutil.copytree(fac, stale)
    meta = json.loads((stale / "run.json").read_text())
    (stale / "run.json").write_text(json.dumps({**meta, "run_id": "0a0b0c0d0e"}))
    cfg = json.loads((stale / "config.json").read_text())
    (stale / "config.json").write_text(json.dumps({**cfg, "priors": {**cfg["priors"], "policy": "policy=expert"}}))
    assert len(collect(out)) == 4 * len(EVAL_FRAMES)  # every directory, without the current runs
    table = read_results(write_results(out, runs))
    assert "0a0b0c0d0e" not in set(table.run_id) and not table.duplicated(["variant", "seed", "frame"]).any()
    pd.testing.assert_frame_equal(table, read_results(reference / "results.csv"))


# ---------------------------------------------------------------------------------- never lose results


def run_dirs(out: Path) -> list[Path]:
    return [p.parent for p in (out / "runs").glob("**/run.json")]


def wait_unlocked(dirs: list[Path], timeout: float = 30) -> None:
    """Until no process holds a lock on these directories (SIGKILLed workers are gone)."""
    deadline = time.time() + timeout
    for d in dirs:
        while True:
            fd = os.open(d / ".lock", os.O_RDWR | os.O_CREAT)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                fcntl.flock(fd, fcntl.LOCK_UN)
                break
            except BlockingIOError:
                assert time.time() < deadline, f"{d} still locked"
                time.sleep(0.1)
            finally:
                os.close(fd)


def test_sigkilled_bench_resumes_to_the_same_results(suites, reference, tmp_path):
    """SIGKILL a whole bench (its workers too) with one run finished and another mid-way, re-run
    it: every run finishes and results.csv is what an uninterrupted bench writes, with no row
    counted twice. While it runs, a second bench on the same --out is refused."""
    out = tmp_path / "bench"
    args = bench_args(suites["tiny"], out)
    with open(tmp_path / "stdout", "w") as so, open(tmp_path / "stderr", "w") as se:
        proc = subprocess.Popen([sys.executable, "-m", "priorzoo.cli", *args], cwd=ROOT, env=subprocess_env(),
                                stdout=so, stderr=se, start_new_session=True)  # fmt: skip
    refused, killed_at = None, None
    try:
        deadline = time.time() + 240
        while time.time() < deadline:
            assert proc.poll() is None, "the bench ended before it could be killed: " + \
                (tmp_path / "stderr").read_text()[-2000:]  # fmt: skip
            if (out / "results.csv").exists():  # valid at any moment
                assert list(read_results(out / "results.csv").columns) == RESULT_COLUMNS
            if refused is None and (out / ".lock").exists() and (out / ".lock").read_text().strip() == str(proc.pid):
                refused = run_cli(*args, timeout=120)  # 4. a second bench on the same --out
            frames = [last_eval_frame(d) for d in run_dirs(out)]
            if FRAMES in frames and any(0 < f < FRAMES for f in frames):
                time.sleep(0.5)  # into the next episode, past the mid-way checkpoint
                os.killpg(proc.pid, signal.SIGKILL)
                killed_at = frames
                break
            time.sleep(0.1)
        assert killed_at is not None, "no moment with one run finished and another mid-way"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    assert refused is not None, "the bench never wrote its pid into OUT/.lock"
    assert_cli_usage_error(refused, f"another bench (pid {proc.pid})", str(out))
    wait_unlocked(run_dirs(out))  # the killed workers' locks are gone with them

    frames = [last_eval_frame(d) for d in run_dirs(out)]
    assert frames.count(FRAMES) < 3, f"every run had finished already: {frames}"
    kept = read_results(out / "results.csv")  # what the killed bench left: valid, and kept below
    assert len(kept) >= len(EVAL_FRAMES)

    res = run_cli(*args, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    m = re.search(r"3 runs, (\d) already finished, (\d) to run, (\d) of them resuming", res.stdout)
    assert m and int(m.group(1)) >= 1 and int(m.group(2)) >= int(m.group(3)) >= 1, res.stdout  # the mid-way one
    runs = expand(load_suite(str(suites["tiny"])), "cpu")
    assert all(is_finished(r, r.directory(out)) for r in runs)
    table = read_results(out / "results.csv")
    assert len(table) == len(runs) * len(EVAL_FRAMES) and not table.duplicated(["run_id", "frame"]).any()
    pd.testing.assert_frame_equal(comparable(table), comparable(read_results(reference / "results.csv")))
    merged = kept.merge(table, on=["run_id", "frame"], suffixes=("", "_now"))  # the kept rows stay as they were
    assert len(merged) == len(kept) and (merged.success_rate == merged.success_rate_now).all()
    assert (merged.wall_time == merged.wall_time_now).all()


def test_ctrl_c_stops_the_bench_and_starts_no_queued_run(suites, tmp_path):
    """Ctrl-C (SIGINT to the process group, as a terminal sends it) while the first of 3 runs
    trains on 1 worker: that run checkpoints, the runs already queued to the worker do not
    start, the bench exits; re-running it finishes everything."""
    out = tmp_path / "bench"
    args = ["bench", str(suites["tiny"]), "--out", str(out), "--workers", "1", "--scale", "cpu"]
    proc = subprocess.Popen([sys.executable, "-m", "priorzoo.cli", *args], cwd=ROOT, env=subprocess_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
    try:
        deadline = time.time() + 180
        while not any(0 < last_eval_frame(d) < FRAMES for d in run_dirs(out)):
            assert proc.poll() is None and time.time() < deadline, proc.stderr.read()[-2000:] if proc.poll() else "too slow"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "Traceback" not in stderr, stderr[-2000:]
    started = [d for d in run_dirs(out) if (d / "train.csv").exists() or (d / "replay").exists()]
    assert len(started) == 1, f"runs started after Ctrl-C: {started}"
    res = run_cli(*args, timeout=300)
    assert res.returncode == 0 and "3 runs, 0 already finished, 3 to run" in res.stdout, res.stdout + res.stderr[-2000:]
    assert all(is_finished(r, r.directory(out)) for r in expand(load_suite(str(suites["tiny"])), "cpu"))


@pytest.mark.parametrize(("executor", "signum"),
                         [("local", signal.SIGINT), ("ray", signal.SIGINT), ("local", signal.SIGTERM)])
def test_a_signal_to_the_bench_process_alone_stops_its_worker(executor, signum, suites, tmp_path):
    """`kill -INT PID` or `kill PID` (SIGTERM) of the bench (a scheduler, a script) reaches no
    worker (a Ray worker is in no process group of ours at all): the bench tells them, and the
    training run checkpoints after its episode instead of running to its end, where a worker left
    to itself would train on as an orphan. The bench is started as a shell starts a
    background job, with SIGINT ignored: it still stops. It is pinned to one core, as a second
    bench beside another is (`taskset`): with --workers 1 one run trains at a time, also on Ray
    (which counts every core of the machine)."""
    if executor == "ray":
        pytest.importorskip("ray")

    def background_job_on_one_core() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

    out, frames = tmp_path / "bench", 6 * FRAMES  # 12 episodes: far from done when the signal comes
    args = ["bench", str(suites["tiny"]), "--out", str(out), "--workers", "1", "--scale", "cpu",
            "--frames", str(frames), "--video-every", "0", "--executor", executor]  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-m", "priorzoo.cli", *args], cwd=ROOT,
                            env={**subprocess_env(), "RAY_USAGE_STATS_ENABLED": "0"},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=background_job_on_one_core)  # fmt: skip
    try:
        deadline = time.time() + 180
        while not any(last_eval_frame(d) > 0 for d in run_dirs(out)):
            assert proc.poll() is None and time.time() < deadline, proc.stderr.read()[-2000:] if proc.poll() else "too slow"
            time.sleep(0.05)
        proc.send_signal(signum)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "Traceback" not in stderr, stderr[-2000:]
    (started,) = [d for d in run_dirs(out) if (d / "train.csv").exists()]
    reached = int(pd.read_csv(started / "train.csv").frame.max())
    assert reached < frames and (started / CHECKPOINT).exists(), f"trained to {reached} of {frames} frames"


def test_two_trainers_on_one_run_dir(suites, tmp_path):
    """A `priorzoo train` holds a run directory; the bench's trainer for that run is refused with
    a one-line reason naming it, and the bench counts the run as failed (it neither stops nor
    waits for every other run and then raises)."""
    runs = expand(load_suite(str(suites["tiny"])), "cpu")[:1]
    d = runs[0].directory(tmp_path)
    first = popen_cli("train", "--task", "drawer-close", "--obs", "state", "--frames", "100000",
                      "--eval-every", "50000", "--eval-episodes", "1", "--out", str(d))  # fmt: skip
    log = []
    try:
        deadline = time.time() + 120
        while not ((d / ".lock").exists() and (d / ".lock").read_text().strip() == str(first.pid)):
            assert first.poll() is None and time.time() < deadline, first.communicate()[1][-2000:]
            time.sleep(0.1)
        assert execute(runs, tmp_path, workers=2, log=log.append) == 1
        assert first.poll() is None  # still training: the refusal was the lock's
    finally:
        first.kill()
        first.communicate(timeout=60)
    assert f"1 worker(s) x {usable_cpus()} thread(s)" in log[0], log  # one run: one worker, every core
    failed = [m for m in log if "FAILED" in m]
    assert len(failed) == 1 and "\n" not in failed[0], log
    assert f"another training run (pid {first.pid}) is using '{d}'" in failed[0], failed[0]
    assert not (d / "run.json").exists()  # the refused run did not label the other trainer's results
    table = read_results(tmp_path / "results.csv")  # there from the start: a valid (empty) table
    assert list(table.columns) == RESULT_COLUMNS and table.empty


# ---------------------------------------------------------------------------------- Ray


def test_ray_runtime_env(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    env = ray_runtime_env()["env_vars"]
    assert env["MUJOCO_GL"] == "osmesa"
    assert env["PYTHONPATH"].split(os.pathsep)[0] == str(ROOT)  # this checkout first on the workers' path


def test_ray_executor_writes_the_same_store(suites, reference, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    res = run_cli(*bench_args(suites["tiny2"], out, "--executor", "ray"), timeout=420,
                  env={"RAY_USAGE_STATS_ENABLED": "0"})  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    assert "2 runs, 0 already finished, 2 to run (ray" in res.stdout, res.stdout
    table = read_results(out / "results.csv")
    assert list(table.columns) == RESULT_COLUMNS and len(table) == 2 * len(EVAL_FRAMES)
    ref = read_results(reference / "results.csv")
    pd.testing.assert_frame_equal(comparable(table), comparable(ref[ref.variant.isin(table.variant)]))
    for r in expand(load_suite(str(suites["tiny2"])), "cpu"):
        assert json.loads((r.directory(out) / "run.json").read_text())["run_id"] == r.run_id
        assert (r.directory(out) / "checkpoint.pt").is_file()


# ---------------------------------------------------------------------------------- SLURM (submitit)


def array_tasks(folder: Path) -> list[int]:
    """The pids of the array tasks submitit's local executor runs for a bench: each task's command
    line names the bench's log folder (`python -u -m submitit.core._submit OUT/slurm`)."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            cmd = (proc / "cmdline").read_bytes().split(b"\0") if proc.name.isdigit() else []
        except OSError:  # gone meanwhile
            continue
        if b"submitit.core._submit" in cmd and str(folder).encode() in cmd:
            pids.append(int(proc.name))
    return sorted(pids)


def test_slurm_job_array_requeues_a_preempted_task_and_resumes_a_killed_one(suites, reference, tmp_path):
    """`--executor slurm` through submitit's local executor and the real bench: one job array, a
    task per group of runs. One task is preempted (SIGUSR2, as SLURM signals before preempting or
    at the time limit): it is requeued and resumes from its checkpoint. The other is SIGKILLed:
    the bench counts its run as failed in one line; re-run, it resumes from its last checkpoint.
    Both end with the same results as the local executor's runs, the rows written before the
    interruptions unchanged."""
    pytest.importorskip("submitit")
    out, frames = tmp_path / "bench", 2 * FRAMES
    args = bench_args(suites["tiny2"], out, "--executor", "slurm", "--slurm-cluster", "local", "--slurm-cpus", "1",
                      "--frames", str(frames), "--video-every", "0")  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-m", "priorzoo.cli", *args], cwd=ROOT, env=subprocess_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
    try:
        deadline = time.time() + 240
        while not (len(run_dirs(out)) == 2 and all(last_eval_frame(d) >= EVAL_EVERY for d in run_dirs(out))):
            assert proc.poll() is None and time.time() < deadline, proc.stderr.read()[-2000:] if proc.poll() else "too slow"
            time.sleep(0.1)
        preempted, killed = array_tasks(out / "slurm")
        os.kill(preempted, signal.SIGUSR2)
        os.kill(killed, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 2 and "Traceback" not in stderr, stderr[-2000:]
    assert re.search(r"submitted job array \d+ \(2 task\(s\)\)", stdout), stdout
    assert stderr.strip().splitlines()[-1] == "error: 1 run(s) failed; see the messages above and re-run to retry them"
    failed = [line for line in stdout.splitlines() if "FAILED" in line]
    assert len(failed) == 1, stdout
    assert "Requeued job" in "".join(p.read_text() for p in (out / "slurm").glob("*_log.*"))
    runs = expand(load_suite(str(suites["tiny2"])), "cpu", frames=frames, video_every=0)
    assert sorted(is_finished(r, r.directory(out)) for r in runs) == [False, True]
    kept = read_results(out / "results.csv")

    res = run_cli(*args, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "2 runs, 1 already finished, 1 to run, 1 of them resuming (slurm" in res.stdout, res.stdout
    table = read_results(out / "results.csv")
    assert all(is_finished(r, r.directory(out)) for r in runs)
    assert len(table) == 2 * (frames // EVAL_EVERY + 1) and not table.duplicated(["run_id", "frame"]).any()
    ref = read_results(reference / "results.csv")  # the same runs to FRAMES: the first evaluations are theirs
    first = table[table.frame <= FRAMES]
    pd.testing.assert_frame_equal(comparable(first), comparable(ref[ref.variant.isin(table.variant)]))
    merged = kept.merge(table, on=["run_id", "frame"], suffixes=("", "_now"))  # resumed, not trained again
    assert len(merged) == len(kept) and (merged.wall_time == merged.wall_time_now).all()


def test_a_slurm_task_that_found_the_disk_full_is_read_as_a_full_disk(tmp_path):
    """A SLURM array task's error keeps only the text of the worker's traceback (submitit's
    FailedJobError): read from it, a full disk stops the bench as on the other executors, naming
    the file; any other error stays that task's failure alone."""
    submitit = pytest.importorskip("submitit")

    def fail_writing(code: int) -> None:  # defined here: the task unpickles it by value, not from this module
        raise OSError(code, os.strerror(code), "/results/bench/runs/seed1/eval.csv")

    executor = submitit.AutoExecutor(folder=tmp_path / "slurm", cluster="local")
    jobs = [executor.submit(fail_writing, code) for code in (errno.ENOSPC, errno.EACCES)]
    errors = [job.exception() for job in jobs]
    assert all(isinstance(e, submitit.core.utils.FailedJobError) for e in errors), errors
    full, other = (full_disk_error(e) for e in errors)
    assert isinstance(full, OSError) and full.errno == errno.ENOSPC, errors[0]
    assert full.filename == "/results/bench/runs/seed1/eval.csv"
    assert other is None and full_disk_error(RuntimeError(str(errors[0]))) is None  # only submitit's text is read


def test_slurm_mistakes_are_one_line(suites, tmp_path):
    for extra, words in [(("--slurm-cluster", "lsf"), ("unknown SLURM cluster 'lsf'", "local, slurm")),
                         (("--slurm-sbatch", "account"), ("--slurm-sbatch 'account' is not KEY=VALUE",)),
                         ((), ("no SLURM on this machine", "--slurm-cluster local"))]:  # fmt: skip
        if not extra and shutil.which("sbatch"):
            continue
        res = run_cli(*bench_args(suites["tiny"], tmp_path / "b", "--executor", "slurm", *extra))
        assert_cli_usage_error(res, *words)
        assert not (tmp_path / "b").exists()  # refused before the bench directory is made


# ---------------------------------------------------------------------------------- figures


def test_figures_writes_the_report(reference, tmp_path):
    out = tmp_path / "fig"
    res = run_cli("figures", str(reference), "--out", str(out), timeout=180)
    assert res.returncode == 0, res.stderr[-3000:]
    assert f"report: {out / 'README.md'}" in res.stdout
    for name in ("README.md", "curves.png", "curves.pdf", "frames_to_threshold.md", "frames_to_threshold.csv",
                 "final_success.md", "final_success.csv", "aggregates.md", "improvement.md"):  # fmt: skip
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    readme = (out / "README.md").read_text()
    assert "curves.png" in readme and all(v in readme for v in VARIANTS)
    assert (out / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "nothing").mkdir()
    with pytest.raises(UsageError) as e:  # the same path as the CLI's, without another process
        write_bench_report(tmp_path / "nothing", out=out)
    one_line_error(e, "no results.csv", "nothing")


def test_figures_of_finished_runs_leave_out_a_run_in_progress(reference, tmp_path):
    bench = tmp_path / "bench"
    shutil.copytree(reference, bench, ignore=shutil.ignore_patterns("replay", "videos", "tb", "*.pt"))
    config = next((bench / "runs").glob("**/config.json"))  # one run asks for more frames than it has
    cfg = json.loads(config.read_text())
    config.write_text(json.dumps({**cfg, "frames": cfg["frames"] * 2}))
    res = run_cli("figures", str(bench), "--finished", "--out", str(tmp_path / "fig"), timeout=180)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "2 runs:" in (tmp_path / "fig" / "README.md").read_text()
    assert "3 runs:" in write_bench_report(bench, out=tmp_path / "all").read_text()
    for other in (bench / "runs").glob("**/config.json"):
        other.write_text(json.dumps({**json.loads(other.read_text()), "frames": cfg["frames"] * 2}))
    with pytest.raises(UsageError) as e:
        write_bench_report(bench, out=tmp_path / "none", finished=True)
    one_line_error(e, "has reached its frames", "--finished")


def test_stage_finished_stages_the_finished_runs_and_cuts_the_table(reference, tmp_path):
    repo = tmp_path / "repo"
    bench = repo / "reports" / "bench"
    shutil.copytree(reference, bench, ignore=shutil.ignore_patterns("tb"))
    subprocess.run(["git", "init", "-q", str(repo)], check=True)
    unfinished = next((bench / "runs").glob("**/config.json"))
    cfg = json.loads(unfinished.read_text())
    unfinished.write_text(json.dumps({**cfg, "frames": cfg["frames"] * 2}))
    script = ROOT / "scripts" / "stage_finished.py"
    res = subprocess.run([sys.executable, str(script), "reports/bench"], cwd=repo, env=subprocess_env(),
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    assert "2 finished runs staged" in res.stdout, res.stdout
    staged = subprocess.run(["git", "diff", "--cached", "--name-only"], cwd=repo, capture_output=True, text=True,
                            check=True).stdout.split()  # fmt: skip
    finished = sorted(str(c.parent.relative_to(repo)) for c in (bench / "runs").glob("**/config.json")
                      if c != unfinished)  # fmt: skip
    expected = ["reports/bench/results.csv"] + [f"{d}/{name}" for d in finished
                                                 for name in ("config.json", "eval.csv", "run.json", "train.csv")]
    assert sorted(staged) == sorted(expected)  # no replay, checkpoint or video; nothing of the run in progress
    table = read_results(bench / "results.csv")
    in_progress = json.loads((unfinished.parent / "run.json").read_text())["run_id"]
    assert table.run_id.nunique() == 2 and in_progress not in set(table.run_id)
    # no directory named: the figures' directories the claims read (here only fig2 exists)
    shutil.copytree(bench, repo / "reports" / "fig2")
    subprocess.run(["git", "reset", "-q"], cwd=repo, check=True)
    res = subprocess.run([sys.executable, str(script)], cwd=repo, env=subprocess_env(),
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0 and res.stdout.splitlines() == ["reports/fig2: 2 finished runs staged"], res
    staged = subprocess.run(["git", "diff", "--cached", "--name-only"], cwd=repo, capture_output=True, text=True,
                            check=True).stdout.split()  # fmt: skip
    assert sorted(staged) == sorted(p.replace("reports/bench/", "reports/fig2/") for p in expected)
    res = subprocess.run([sys.executable, str(script), "reports/nowhere"], cwd=repo, env=subprocess_env(),
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert res.returncode == 1 and res.stderr.strip().splitlines() == [
        "error: 'reports/nowhere' holds no results.csv (expected a bench directory, e.g. reports/fig2)"]
