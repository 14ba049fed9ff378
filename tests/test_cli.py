"""The command line: user mistakes are one line on stderr, exit code 2 (through a real subprocess, or
in this process for the checks that come before any work)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import assert_cli_usage_error, run_cli, run_cli_here, run_group

from priorzoo.priors import list_priors
from priorzoo.tasks import PAPER_TASKS


def test_unknown_task():
    res = run_cli("train", "--task", "drawer-opn", "--obs", "state")
    line = assert_cli_usage_error(res, "drawer-opn", "did you mean")
    assert "drawer-open" in line


def test_frames_zero(tmp_path):
    res = run_cli("train", "--task", "drawer-close", "--obs", "state", "--frames", "0", "--out", str(tmp_path / "r"))
    assert_cli_usage_error(res, "--frames", "0")
    assert not (tmp_path / "r").exists()


def test_set_overrides_hyperparameters():
    from priorzoo.config import make_config, parse_settings

    cfg = make_config("drawer-close", obs="state", **parse_settings(["lr=3e-4", "update_every_steps=1"]))
    assert cfg.agent.lr == 3e-4 and cfg.update_every_steps == 1 and isinstance(cfg.update_every_steps, int)
    res = run_cli("train", "--task", "drawer-close", "--set", "lrr=3")
    assert_cli_usage_error(res, "lrr", "did you mean 'lr'")
    res = run_cli("train", "--task", "drawer-close", "--set", "batch_size=big")
    assert_cli_usage_error(res, "batch_size=big", "not a number")


def test_unwritable_out(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    out = blocker / "run"
    res = run_cli("train", "--task", "drawer-close", "--obs", "state", "--frames", "500",
                  "--eval-episodes", "1", "--out", str(out))
    assert_cli_usage_error(res, str(out))


def test_error_after_the_renderer_exists(tmp_path):
    """A bad checkpoint is found once the rendering env is built: still one line (the renderer is
    closed before exit, not left to the interpreter's shutdown, where EGL teardown fails)."""
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"not a checkpoint")
    res = run_cli("train", "--task", "drawer-close", "--obs", "state", "--prior", f"value=vip@{garbage}",
                  "--out", str(tmp_path / "r"))  # fmt: skip
    assert_cli_usage_error(res, str(garbage), "not a torch checkpoint")


def test_unclosed_renderer_is_closed_at_exit():
    """A script that never closes its rendering env exits without GL teardown tracebacks."""
    import subprocess
    import sys

    from conftest import ROOT, subprocess_env

    code = ("from priorzoo.envs import MetaWorldEnv; from priorzoo.tasks import get_task; "
            "env = MetaWorldEnv(get_task('drawer-close'), 0, render=True); env.reset(1); print(env.render().shape)")  # fmt: skip
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=subprocess_env(), capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0 and res.stdout.strip() == "(3, 84, 84)", res.stderr[-2000:]
    assert res.stderr.strip() == "", res.stderr[-2000:]


# Every command checks its numbers and paths before any work: one line naming the value and what
# is accepted, exit code 2.
BAD_INPUT = [
    (("train", "--obs", "state", "--seed", "-1"), ("--seed -1", "0 to 4294967295")),
    (("train", "--obs", "state", "--seed", "4294967296"), ("4294967296", "0 to 4294967295")),
    (("train", "--obs", "state", "--eval-episodes", "0"), ("--eval-episodes 0", ">= 1")),
    (("train", "--obs", "state", "--alpha", "-1"), ("--alpha -1", ">= 0")),
    (("train", "--obs", "state", "--set", "discount=1.5"), ("discount 1.5", "0 to 1")),
    (("train", "--obs", "state", "--set", "lr=0"), ("lr 0", "> 0")),
    (("bench", "--seeds", "0"), ("--seeds 0", ">= 1")),
    (("bench", "--frames", "-5"), ("--frames -5", ">= 1")),
    (("bench", "--workers", "0"), ("--workers 0", ">= 1")),
    (("train", "--obs", "state", "--logger", "bogus"), ("unknown logger 'bogus'", "accepted: csv, tensorboard, wandb")),
    (("train", "--obs", "state", "--video-every", "-1"), ("--video-every -1", ">= 0")),
    (("bench", "--logger", "tensorbord"), ("unknown logger 'tensorbord'", "did you mean 'tensorboard'")),
    (("bench", "--video-every", "-2"), ("--video-every -2", ">= 0")),
    (("priors", "eval", "policy=expert", "--episodes", "0"), ("--episodes 0", ">= 1")),
    (("priors", "eval", "policy=expert", "--seed", "-3"), ("--seed -3", "0 to 4294967295")),
    (("priors", "eval", "policy=expert", "--out", "{tmp}"), ("is a directory",)),
    (("priors", "show", "value=vip@{garbage}"), ("garbage.safetensors", "not a torch checkpoint")),
    (("priors", "show", "value=oracle@{tmp}"), ("not a run directory",)),
    (("priors", "show", "policy=distilled@{tmp}"), ("not a prior checkpoint folder",)),
    (("priors", "profile", "policy=expert", "--task", "hammer"), ("'policy=expert' is a policy prior", "value=")),
    (("priors", "profile", "value=goal-distance", "--task", "hammer", "--points", "1"), ("--points 1", ">= 2")),
    (("distill", "data", "--seed", "-1"), ("--seed -1", "0 to 4294967295")),
    (("distill", "data", "--noisy", "-2"), ("--noisy -2", ">= 0")),
    (("distill", "data", "--out", "{file}/data"), ("cannot write to data directory", "Not a directory")),
    (("distill", "idm", "--epochs", "0"), ("--epochs 0", ">= 1")),
    (("distill", "idm", "--lr", "0"), ("--lr 0", "> 0")),
    (("distill", "idm", "--window", "3"), ("window of 3 frames", "an even number >= 2")),
    (("distill", "idm", "--val-fraction", "1"), ("--val-fraction 1", "excluding 1")),
    (("distill", "idm", "--out", "{file}/idm"), ("cannot write to checkpoint folder",)),
    (("distill", "vip", "--gamma", "0"), ("--gamma 0", "0 to 1 (excluding 0)")),
    (("distill", "policy", "--threads", "0"), ("--threads 0", ">= 1")),
    (("distill", "policy", "--labels", "oracle"), ("unknown --labels 'oracle'", "accepted: idm, true")),
    (("publish", "{file}", "--repo", "org/name"), ("is a file; expected a directory",)),
    (("pull", "org/name", "--out", "{file}/pulled"), ("cannot write to --out folder",)),
    (("figures", "{tmp}/missing.csv"), ("no results file",)),
    (("eval", "{tmp}"), ("not a run directory", "no config.json and no checkpoint.pt")),
    (("bench", "--executor", "sge"), ("unknown executor 'sge'", "local, ray, slurm")),
    (("bench", "fig2", "--tasks", "drawer-close", "--variants", "DrQ-v2 (dense reward) 3x frames"),
     ("no run on drawer-close", "runs only on bin-picking, door-open, hammer")),
    # every accepted name is shown, unless a command lists a long list
    (("train", "--obs", "state", "--set", "nope=1"), ("unknown --set key 'nope'", "std_steps, stddev_clip, success_bc")),
    (("bench", "no-such-suite"), ("unknown suite 'no-such-suite'", "fig7, learned, tuning")),
    (("train", "--task", "drawer-opn"), ("did you mean 'drawer-open'", "... (50 in all: `priorzoo tasks --all`)")),
]

# Every command that writes, given a path under a regular file (or the file itself): one line
# naming the path, nothing written (the issue's `claims --out FILE/x/claims.md` traceback).
UNWRITABLE = [
    (("train", "--obs", "state", "--out", "{file}/x"), ("cannot write to run directory '{file}/x'", "Not a directory")),
    (("train", "--obs", "state", "--out", "{file}"), ("run directory '{file}'", "it is a file, not a directory")),
    (("bench", "--out", "{file}/x"), ("cannot write to bench directory '{file}/x'",)),
    (("tune", "--out", "{file}/x"), ("cannot write to bench directory '{file}/x'",)),
    # a dry run writes nothing, but says what the bench would refuse
    (("bench", "--dry-run", "--out", "{file}"), ("bench directory '{file}'", "it is a file, not a directory")),
    (("bench", "--dry-run", "--out", "{file}/x"), ("bench directory '{file}/x'", "Not a directory", "is a file")),
    (("bench", "--dry-run", "--reuse", "{file}"), ("--reuse: '{file}' is not a directory",)),
    (("figures", "reports/demo", "--out", "{file}/x"), ("cannot write to report directory '{file}/x'",)),
    (("claims", "--out", "{file}/x/claims.md"), ("the directory of claims table '{file}/x'", "Not a directory")),
    (("priors", "eval", "policy=expert", "--out", "{file}/x/q.csv"), ("quality CSV '{file}/x'",)),
    (("priors", "eval", "policy=expert", "--video", "{file}/x"), ("cannot write to video directory '{file}/x'",)),
    (("priors", "profile", "value=goal-distance", "--task", "hammer", "--out", "{file}/x/p.csv"), ("'{file}/x'",)),
    (("distill", "idm", "--work", "{file}/x"), ("cannot write to work folder '{file}/x'",)),
    (("distill", "success", "--report-csv", "{file}/x/q.csv"), ("quality CSV '{file}/x'",)),
    (("distill", "report", "--out", "{file}/x/q.md"), ("the directory of quality report '{file}/x'",)),
    (("cards", "--cards", "{file}/x"), ("cannot write to model card folder '{file}/x'",)),
]


@pytest.mark.parametrize("args,words", BAD_INPUT + UNWRITABLE, ids=[" ".join(a[:3]) for a, _ in BAD_INPUT + UNWRITABLE])
def test_bad_input_is_one_line(tmp_path, args, words):
    garbage, blocker = tmp_path / "garbage.safetensors", tmp_path / "file"
    garbage.write_bytes(b"\x00" * 64)
    blocker.write_text("a file, not a directory")
    before = sorted(p.name for p in tmp_path.iterdir())
    args = [a.format(tmp=tmp_path, garbage=garbage, file=blocker) for a in args]
    res = run_cli_here(*args)
    assert_cli_usage_error(res, *(w.format(file=blocker) for w in words))
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing was written


@pytest.mark.parametrize("spec,words", [
    ("policy=discretized-150", ("150", "out of range")),
    ("polcy=expert", ("polcy", "did you mean 'policy'")),
    ("value=oracle", ("checkpoint",)),
])
def test_bad_prior(tmp_path, spec, words):
    res = run_cli("train", "--task", "drawer-close", "--obs", "state", "--prior", spec, "--out", str(tmp_path / "r"))
    assert_cli_usage_error(res, *words)


def test_prior_kind_twice(tmp_path):
    res = run_cli("train", "--task", "drawer-close", "--obs", "state", "--prior", "policy=expert",
                  "--prior", "policy=none", "--out", str(tmp_path / "r"))
    assert_cli_usage_error(res, "twice")


def test_priors_list():
    res = run_cli("priors", "list")
    assert res.returncode == 0, res.stderr
    rows = [line.split() for line in res.stdout.splitlines()[1:] if line.strip()]
    listed = {(r[0], r[1]) for r in rows}
    for p in list_priors():
        sig = p.signature() + (":POLICY" if p.wraps else "") + ("[@PATH]" if p.shipped else "@PATH" if p.checkpoint else "")
        assert (p.kind, sig) in listed, (p.kind, sig, res.stdout)
    for kind in ("policy", "value", "success"):
        assert (kind, "none") in listed
    assert len(rows) == len(list_priors()) + 3


def test_priors_show():
    res = run_cli("priors", "show", "policy=discretized-50")
    assert res.returncode == 0, res.stderr
    assert "noise" in res.stdout and "50%" in res.stdout and "policy=expert" in res.stdout
    assert_cli_usage_error(run_cli("priors", "show", "policy=discretized-x"), "'x'", "not a number")


def test_make_config_mistakes():
    """The same checks the CLI relies on, in-process (cheaper than one subprocess each)."""
    from priorzoo.config import make_config
    from priorzoo.errors import UsageError

    with pytest.raises(UsageError, match="did you mean 'pixels'"):
        make_config("drawer-close", obs="pixel")
    with pytest.raises(UsageError, match="did you mean 'drqv2'"):
        make_config("drawer-close", method="drqv2x")
    for name in ("frames", "eval_every_frames", "eval_episodes", "batch_size"):
        with pytest.raises(UsageError, match="0 is out of range; accepted: >= 1"):
            make_config("drawer-close", obs="state", **{name: 0})
    with pytest.raises(UsageError, match="--seed -1 is out of range"):  # the Python API checks too
        make_config("drawer-close", obs="state", seed=-1)
    cfg = make_config("drawer-close", obs="state", priors=("policy=none",))
    assert cfg.agent.beta == 0.0 and str(cfg.priors["policy"]) == "policy=none"
    cfg = make_config("drawer-close", obs="state", method="drqv2")
    assert cfg.reward.source == "dense" and cfg.agent.beta == 0.0
    assert set(map(str, cfg.priors.values())) == {"policy=none", "value=none", "success=none"}
    cfg = make_config("drawer-close", obs="state", alpha=1.0, beta=0.5, hidden_dim=64, batch_size=16)
    assert (cfg.reward.alpha, cfg.agent.beta, cfg.agent.hidden_dim, cfg.batch_size) == (1.0, 0.5, 64, 16)
    assert make_config("drawer-close", obs="pixels").agent.hidden_dim == 1024


def test_tasks():
    res = run_cli("tasks")
    assert res.returncode == 0, res.stderr
    lines = [line for line in res.stdout.splitlines() if line.strip()]
    assert len(lines) == 8
    names = [line.split()[0] for line in lines]
    assert names == sorted(PAPER_TASKS)
    for line in lines:
        name = line.split()[0]
        horizon, camera = PAPER_TASKS[name]
        assert f"{name}-v3" in line and f"horizon {horizon}" in line and f"camera {camera}" in line


@pytest.mark.parametrize("args", [("train", "--frames", "many"), ("train", "--bogus"), ("nosuchcmd",)])
def test_click_usage_error_is_not_a_traceback(args):
    """Mistakes the argument parser catches are user mistakes too: short message, exit code 2."""
    res = run_cli(*args)
    assert "Traceback" not in res.stderr, res.stderr[-1500:]
    assert res.returncode == 2, res.returncode


@pytest.mark.parametrize("command, target, resumes", [
    (("figures", "reports/fig2"), "priorzoo.bench.store.write_bench_report", False),
    (("bench", "tiny"), "priorzoo.bench.run.run_bench", True),
])  # fmt: skip
def test_ctrl_c_says_whether_rerunning_resumes(command, target, resumes, monkeypatch, capsys):
    """Ctrl-C exits with 130 and one line, no traceback; only a command that checkpoints as it goes
    says that its progress is kept (a report render keeps nothing)."""
    from priorzoo import cli

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(target, interrupted)
    monkeypatch.setattr("sys.argv", ["priorzoo", *command])
    with pytest.raises(SystemExit) as exit_:
        cli.main()
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 130 and line.startswith("interrupted"), line
    assert ("re-run the same command to resume" in line) == resumes, line


def test_a_full_disk_is_one_line_naming_the_file_and_keeps_what_was_written(tmp_path, monkeypatch, capsys):
    """No space left: exit code 1 and one line naming the file that was being written (not its
    temporary), no traceback; the file keeps its old content and no temporary is left behind."""
    import errno

    import typer

    from priorzoo import cli
    from priorzoo.files import atomic_write

    target = tmp_path / "results.csv"
    target.write_text("old")
    app = typer.Typer()

    @app.command()
    def write() -> None:
        atomic_write(target, "new")

    def full(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_text", full)
    monkeypatch.setattr("sys.argv", ["priorzoo"])
    with pytest.raises(SystemExit) as exit_:
        cli.main(app)
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 1, exit_.value.code
    assert line.startswith("error: no space left") and f"'{target}'" in line and "--drop-replay" in line, line
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["results.csv"]


def test_a_timed_out_command_leaves_no_process_behind(tmp_path):
    """run_cli's runner kills a timed-out command's whole process group: a bench's workers (here
    a grandchild) do not go on beside the next tests."""
    pid_file = tmp_path / "grandchild"
    parent = ("import subprocess, sys, time; "  # the grandchild holds no pipe of the runner's: nothing waits for it
              "child = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)'], "
              "stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL); "
              f"open({str(pid_file)!r}, 'w').write(str(child.pid)); time.sleep(600)")  # fmt: skip
    with pytest.raises(subprocess.TimeoutExpired):
        run_group([sys.executable, "-c", parent], timeout=5)
    grandchild = int(pid_file.read_text())
    try:
        deadline = time.time() + 10
        while _alive(grandchild) and time.time() < deadline:  # SIGKILL is delivered, not awaited
            time.sleep(0.1)
        assert not _alive(grandchild), "the grandchild outlived its timed-out parent"
    finally:
        if _alive(grandchild):
            os.kill(grandchild, signal.SIGKILL)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"  # a zombie has exited; only its parent's wait is missing
