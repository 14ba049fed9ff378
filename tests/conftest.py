"""Shared fixtures: one torch thread per process, tiny configs, a subprocess runner for the CLI,
one rendering env per test session (several GL contexts in one process can draw into each other,
FACTS.md), and a tiny trained run directory reused by several tests."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent

# The tiny state config of the brief; `make_config` routes hidden_dim to AgentConfig. No videos:
# filming would give every in-process trainer a GL context next to the session's `render_env`
# (the CLI tests, each in a process of its own, film with the default).
TINY = dict(frames=1500, num_seed_frames=500, eval_every_frames=500, checkpoint_every_frames=500,
            eval_episodes=2, batch_size=32, hidden_dim=32, replay_capacity=100_000, video_every=0)


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    torch.set_num_threads(1)
    yield


# FAC's priors in tiny runs, unless a test names others: state-only, so nothing renders (the
# shipped defaults read frames; tests/test_defaults.py runs those).
STATE_PRIORS = ("policy=discretized", "value=none", "success=env")


def with_state_priors(priors: tuple[str, ...], method: str = "fac") -> tuple[str, ...]:
    from priorzoo.methods import get_method
    from priorzoo.priors import parse_spec

    if not get_method(method).takes_priors:  # a baseline keeps its own priors
        return tuple(priors)
    named = {parse_spec(p).kind for p in priors}
    return tuple(priors) + tuple(p for p in STATE_PRIORS if parse_spec(p).kind not in named)


def tiny_config(task: str = "drawer-close", **overrides):
    from priorzoo.config import make_config

    priors = with_state_priors(overrides.pop("priors", ()), overrides.get("method", "fac"))
    return make_config(task, obs="state", priors=priors, **{**TINY, **overrides})


def subprocess_env() -> dict:
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    env["PYTHONWARNINGS"] = "ignore"
    env["OMP_NUM_THREADS"] = "1"
    return env


def run_cli(*args: str, timeout: float = 120, tiny: bool = False, env: dict | None = None
            ) -> subprocess.CompletedProcess:
    """`python -m priorzoo.cli ARGS` (or the tiny-hyperparameter wrapper around the same CLI)."""
    cmd = [sys.executable, str(TESTS / "_tiny_cli.py")] if tiny else [sys.executable, "-m", "priorzoo.cli"]
    return run_group(cmd + list(args), timeout, env={**subprocess_env(), **(env or {})})


def run_group(cmd: list[str], timeout: float, env: dict | None = None) -> subprocess.CompletedProcess:
    """subprocess.run(cmd, capture_output=True, text=True, timeout=...) in a process group of its
    own, killed whole on a timeout: subprocess.run kills only its child, and a timed-out bench's
    workers would go on training beside the next tests."""
    with subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          start_new_session=True) as proc:  # fmt: skip
        try:
            stdout, stderr = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            raise
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)


def run_cli_here(*args: str) -> subprocess.CompletedProcess:
    """`priorzoo ARGS` in this process (no interpreter start, no imports again: ~3 s less per
    call), as the entry point runs it; its exit code and output as `run_cli` returns them. For
    commands that stop at a check before any work: one that trains or renders belongs in a
    process of its own (`run_cli`)."""
    import contextlib
    import io

    from priorzoo.cli import main

    out, err, argv, cwd = io.StringIO(), io.StringIO(), sys.argv, os.getcwd()
    sys.argv = ["priorzoo", *args]
    os.chdir(ROOT)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main()
                code = 0
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else 1
    finally:
        sys.argv = argv
        os.chdir(cwd)
    return subprocess.CompletedProcess(["priorzoo", *args], code, out.getvalue(), err.getvalue())


def popen_cli(*args: str, tiny: bool = True) -> subprocess.Popen:
    cmd = [sys.executable, str(TESTS / "_tiny_cli.py")] if tiny else [sys.executable, "-m", "priorzoo.cli"]
    return subprocess.Popen(cmd + list(args), cwd=ROOT, env=subprocess_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="session")
def task():
    from priorzoo.tasks import get_task

    return get_task("drawer-close")


@pytest.fixture(scope="session")
def states(task):
    """A batch of real drawer-close states along random-action episodes (several layouts)."""
    from priorzoo.envs import MetaWorldEnv

    env = MetaWorldEnv(task, seed=0)
    rng = np.random.default_rng(0)
    out = []
    for ep in range(4):
        s = env.reset(ep)
        out.append(s.state)
        for _ in range(15):
            s = env.step(rng.uniform(-1, 1, 4))
            out.append(s.state)
    env.close()
    return np.stack(out)  # (64, 39)


@pytest.fixture(scope="session")
def render_env(task):
    """The one rendering env of the test process."""
    from priorzoo.envs import MetaWorldEnv

    env = MetaWorldEnv(task, seed=0, render=True)
    yield env
    env.close()


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A finished tiny state FAC run on drawer-close (config, rows, run dir)."""
    from priorzoo.trainer import train

    out = tmp_path_factory.mktemp("tiny") / "run"
    cfg = tiny_config()
    rows = train(cfg, out, progress=False)
    return cfg, rows, out


def pytest_configure(config):
    # Meta-World's scripted policies warn on every construction; not ours to fix
    config.addinivalue_line("filterwarnings", "ignore:Constant\\(s\\) may be too high:UserWarning")


def assert_cli_usage_error(res: subprocess.CompletedProcess, *words: str) -> str:
    """A CLI mistake: exit code 2, one line on stderr naming `words`, no traceback."""
    assert res.returncode == 2, (res.returncode, res.stderr[-2000:])
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr[-2000:]
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def one_line_error(e: pytest.ExceptionInfo, *words: str) -> str:
    msg = str(e.value)
    assert "\n" not in msg, msg
    for w in words:
        assert w in msg, msg
    return msg
