"""The trainer: run directory contents, resume after SIGKILL, config mismatch, Ctrl-C."""

from __future__ import annotations

import csv
import json
import math
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from conftest import ROOT, popen_cli, run_cli, subprocess_env, tiny_config

from priorzoo.config import TrainConfig
from priorzoo.errors import UsageError
from priorzoo.priors import build_prior
from priorzoo.rundir import CHECKPOINT, episode_seed
from priorzoo.tasks import get_task
from priorzoo.trainer import EVAL_FIELDS, TRAIN_FIELDS, success_errors, train


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_tiny_run_writes_run_dir(tiny_run):
    cfg, rows, out = tiny_run
    assert json.loads((out / "config.json").read_text()) == cfg.to_dict()
    assert TrainConfig.from_dict(json.loads((out / "config.json").read_text())) == cfg

    ev = read_csv(out / "eval.csv")
    assert list(ev[0]) == EVAL_FIELDS
    assert [int(r["frame"]) for r in ev] == [0, 500, 1000, 1500]
    assert [int(r["episode"]) for r in ev] == [0, 4, 8, 12]
    assert [int(r["step"]) for r in ev] == [0, 4 * 63, 8 * 63, 12 * 63]
    assert all(0.0 <= float(r["success_rate"]) <= 1.0 for r in ev)
    assert [float(r["wall_time"]) for r in ev] == sorted(float(r["wall_time"]) for r in ev)
    assert [{k: str(v) for k, v in r.items()} for r in rows] == ev  # returned rows == the file

    tr = read_csv(out / "train.csv")
    assert list(tr[0]) == TRAIN_FIELDS
    assert [int(r["frame"]) for r in tr] == [125 * i for i in range(1, 13)]  # frames add up per episode
    assert [int(r["episode"]) for r in tr] == list(range(1, 13))
    # updates start once step * action_repeat >= num_seed_frames (500): during episode 4
    losses = [float(r["critic_loss"]) for r in tr]
    assert all(math.isnan(x) for x in losses[:3])
    assert all(math.isfinite(x) for x in losses[3:])
    # success=env: the success prior is the env's own success, never wrong
    assert {(r["success_fp"], r["success_fn"]) for r in tr} == {("0.0", "0.0")}

    state = torch.load(out / CHECKPOINT, weights_only=True)
    assert {"agent", "priors", "replay_rng", "replay_episodes", "torch_rng", "counters"} <= set(state)
    assert state["counters"]["frame"] == 1500 and state["counters"]["episode"] == 12
    assert state["replay_episodes"] == 12
    assert not list(out.glob("*.tmp"))

    files = sorted((out / "replay").glob("*.npz"))
    assert [f.name for f in files] == [f"{i:07d}.npz" for i in range(12)]
    policy = build_prior(cfg.priors["policy"], get_task(cfg.task), cfg.seed)
    for f, row in zip(files, tr):
        with np.load(f) as ep:
            assert ep["state"].shape == (64, 39) and ep["action"].shape == (64, 4)
            assert not ep["action"][-1].any()  # padding row
            assert np.all(np.abs(ep["action"]) <= 1)
            # conftest's state priors: discretized expert, ground-truth success, no value; each
            # stored output is the prior's on the stored observation
            assert set(np.unique(ep["prior_action"])) <= {-1.0, 0.0, 1.0}
            np.testing.assert_array_equal(ep["prior_action"], policy({"state": ep["state"]}))
            np.testing.assert_array_equal(ep["prior_success"], ep["success"])
            assert not ep["prior_value"].any()
            # the logged reward is FAC's: alpha * success of the next observations
            alpha = cfg.reward.alpha * cfg.reward.scale
            assert float(row["reward"]) == pytest.approx(alpha * ep["prior_success"][1:].sum(), abs=1e-3)
            assert float(row["success"]) == ep["success"].max()
            assert float(row["return"]) == pytest.approx(float(ep["env_reward"].sum()), rel=1e-5)


def test_success_errors_count_the_rewarded_steps_the_prior_gets_wrong():
    ep = {"success": np.array([1, 0, 0, 0, 1, 1, 0, 0, 0], np.float32),  # step 0, the reset, is not rewarded
          "prior_success": np.array([0, 1, 1, 0, 1, 0, 0, 0, 0], np.float32)}  # fmt: skip
    assert success_errors(ep, has_prior=True) == {"success_fp": 2 / 8, "success_fn": 1 / 8}
    assert all(math.isnan(v) for v in success_errors(ep, has_prior=False).values())


def test_success_errors_script_recomputes_what_train_csv_logged(tmp_path):
    """scripts/success_errors.py (for runs trained before train.csv had the columns) gives, from
    the replay, the trainer's own numbers."""
    out = tmp_path / "run"
    train(tiny_config(priors=("success=noisy-30-0",)), out, progress=False)
    logged = pd.read_csv(out / "train.csv")
    assert logged.success_fp.gt(0).any() and logged.success_fn.eq(0).all()  # 30% false positives, none negative
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "success_errors.py"), str(tmp_path / "e.csv"), str(out)],
                         env=subprocess_env(), capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    again = pd.read_csv(tmp_path / "e.csv")
    columns = ["episode", "frame", "success", "success_fp", "success_fn"]
    pd.testing.assert_frame_equal(again[columns], logged[columns])


def test_episode_seeds_are_independent():
    seeds = {episode_seed(1, split, i) for split in (0, 1) for i in range(50)}
    assert len(seeds) == 100
    assert episode_seed(1, 0, 3) == episode_seed(1, 0, 3) != episode_seed(2, 0, 3)


def copy_run(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_resume_with_other_config_is_usage_error(tiny_run, tmp_path):
    _, _, out = tiny_run
    run = copy_run(out, tmp_path / "run")
    before = (run / "config.json").read_text()
    for change, word in ((dict(seed=2), "seed"), (dict(batch_size=64), "batch_size"),
                         (dict(hidden_dim=64), "hidden_dim"), (dict(priors=("policy=expert",)), "policy")):
        with pytest.raises(UsageError) as info:
            train(tiny_config(**change), run, progress=False)
        msg = str(info.value)
        assert word in msg and "\n" not in msg, msg
    assert (run / "config.json").read_text() == before


def test_extend_finished_run(tiny_run, tmp_path):
    """frames is resumable: a finished run continues from its checkpoint."""
    _, rows, out = tiny_run
    run = copy_run(out, tmp_path / "run")
    more = train(tiny_config(frames=2000), run, progress=False)
    assert [r["frame"] for r in more] == [0, 500, 1000, 1500, 2000]
    assert more[:4] == rows
    assert len(read_csv(run / "train.csv")) == 16
    assert json.loads((run / "config.json").read_text())["frames"] == 2000


# ---- subprocess runs: uninterrupted vs SIGKILL + resume vs Ctrl-C + resume -----------------------

FRAMES = 2000
ARGS = ("train", "--task", "drawer-close", "--obs", "state", "--frames", str(FRAMES), "--eval-every", "500",
        "--eval-episodes", "2", "--threads", "1")


def last_eval_frame(out: Path) -> int:
    try:
        rows = read_csv(out / "eval.csv")
    except (FileNotFoundError, csv.Error):
        return -1
    return int(rows[-1]["frame"]) if rows else -1


def start_and_wait(out: Path, frame: int, timeout: float = 120):
    """Start a tiny CLI run; return the process once its checkpoint at `frame` is on disk."""
    proc = popen_cli(*ARGS, "--out", str(out))
    deadline = time.time() + timeout
    while last_eval_frame(out) < frame:
        if proc.poll() is not None:
            pytest.fail(f"run ended early ({proc.returncode}): {proc.stderr.read()[-2000:]}")
        if time.time() > deadline:
            proc.kill()
            pytest.fail("run did not reach its checkpoint in time")
        time.sleep(0.01)
    return proc


def without(rows: list[dict], key: str) -> list[dict]:
    return [{k: v for k, v in r.items() if k != key} for r in rows]


def agent_tensors(out: Path) -> dict[str, torch.Tensor]:
    state = torch.load(out / CHECKPOINT, weights_only=True)["agent"]
    flat = {}
    for part in ("actor", "critic", "critic_target"):
        for k, v in state[part].items():
            flat[f"{part}.{k}"] = v
    return flat


def assert_same_run(a: Path, b: Path) -> None:
    ea, eb = read_csv(a / "eval.csv"), read_csv(b / "eval.csv")
    assert [int(r["frame"]) for r in ea] == list(range(0, FRAMES + 1, 500))
    assert without(eb, "wall_time") == without(ea, "wall_time")
    assert without(read_csv(b / "train.csv"), "fps") == without(read_csv(a / "train.csv"), "fps")
    ta, tb = agent_tensors(a), agent_tensors(b)
    assert ta.keys() == tb.keys()
    for k in ta:
        assert torch.equal(ta[k], tb[k]), k
    fa, fb = sorted((a / "replay").glob("*.npz")), sorted((b / "replay").glob("*.npz"))
    assert [f.name for f in fa] == [f.name for f in fb]
    for x, y in zip(fa, fb):
        with np.load(x) as ex, np.load(y) as ey:
            for k in ex.files:
                np.testing.assert_array_equal(ex[k], ey[k])


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("A") / "run"
    res = run_cli(*ARGS, "--out", str(out), tiny=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "done:" in res.stdout
    return out


def test_resume_after_sigkill_matches_uninterrupted(uninterrupted, tmp_path):
    out = tmp_path / "B"
    proc = start_and_wait(out, 1000)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    stopped_at = last_eval_frame(out)
    assert 1000 <= stopped_at < FRAMES, "the kill should land mid-run"
    res = run_cli(*ARGS, "--out", str(out), tiny=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert_same_run(uninterrupted, out)


def test_ctrl_c_checkpoints_and_rerun_completes(uninterrupted, tmp_path):
    out = tmp_path / "C"
    proc = start_and_wait(out, 1000)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert "Traceback" not in stderr
    state = torch.load(out / CHECKPOINT, weights_only=True)
    frame = state["counters"]["frame"]
    assert 1000 <= frame < FRAMES and frame % 125 == 0  # stopped early, at an episode boundary
    assert state["replay_episodes"] == state["counters"]["episode"] == frame // 125
    assert len(read_csv(out / "train.csv")) == state["counters"]["episode"]
    assert "done:" not in stdout
    res = run_cli(*ARGS, "--out", str(out), tiny=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert_same_run(uninterrupted, out)
    # checked last so that the checkpoint/resume behaviour above is verified either way:
    # an interrupted run must not look like a success to a calling script
    assert proc.returncode == 130, f"exit code {proc.returncode} after Ctrl-C; stderr: {stderr[-500:]}"
    assert "interrupted; progress up to the last checkpoint is kept: re-run the same command to resume" in stderr


def test_tiny_pixel_run_bf16(tmp_path):
    """The pixel pipeline end to end (rendering, frame stack, bf16 acting and updates), in a
    subprocess so that its GL context is the only one of its process."""
    out = tmp_path / "px"
    extra = json.dumps({"image_size": 36, "num_seed_frames": 250, "batch_size": 16})
    res = run_cli("train", "--task", "drawer-close", "--obs", "pixels", "--bf16", "--frames", "500",
                  "--eval-every", "250", "--eval-episodes", "1", "--threads", "1", "--out", str(out),
                  tiny=True, timeout=300, env={"PRIORZOO_TINY_EXTRA": extra})
    assert res.returncode == 0, res.stderr[-3000:]
    assert [int(r["frame"]) for r in read_csv(out / "eval.csv")] == [0, 250, 500]
    tr = read_csv(out / "train.csv")
    assert len(tr) == 4 and math.isfinite(float(tr[-1]["critic_loss"]))
    with np.load(out / "replay" / "0000003.npz") as ep:
        assert ep["frame"].shape == (64, 3, 36, 36) and ep["frame"].dtype == np.uint8
        assert ep["frame"].max() > 0 and not np.array_equal(ep["frame"][0], ep["frame"][-1])
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["obs"] == "pixels" and cfg["agent"]["bf16"] is True and cfg["image_size"] == 36


EXTENSIONS = dict(priors=("policy=discretized-50",), prior_warmup=True, prior_gate=True, success_bc=1.0,
                  q_norm=2.5, num_expl_steps=300)  # fmt: skip


def test_acting_on_the_prior_stores_what_it_answered(tmp_path):
    """With the prior warm-up and gate the trainer asks the (noisy) policy prior at every step;
    replay stores exactly the answers acted on, and the run resumes exactly."""
    cfg = tiny_config(**EXTENSIONS)
    train(cfg, tmp_path / "a", progress=False)
    files = sorted((tmp_path / "a" / "replay").glob("*.npz"))
    rows = read_csv(tmp_path / "a" / "train.csv")
    warm = 300 // 63 - 1  # episodes wholly inside the warm-up (63 agent steps each)
    for f, row in zip(files[:warm], rows[:warm]):
        with np.load(f) as ep:
            np.testing.assert_array_equal(ep["action"][:-1], ep["prior_action"][:-1])  # acted on the prior
            assert float(row["prior_acts"]) == 1.0
    with np.load(files[-1]) as ep:  # discretized-50: half the steps are uniform noise, not in {-1, 0, 1}
        assert not set(np.unique(ep["prior_action"])) <= {-1.0, 0.0, 1.0}
    assert all(0.0 <= float(r["prior_acts"]) <= 1.0 for r in rows)
    # resumed from its checkpoint at 1000 frames: the same run (the prior's RNG is in the checkpoint)
    train(tiny_config(**{**EXTENSIONS, "frames": 1000}), tmp_path / "b", progress=False)
    train(cfg, tmp_path / "b", progress=False)
    assert without(read_csv(tmp_path / "b" / "eval.csv"), "wall_time") == without(read_csv(tmp_path / "a" / "eval.csv"), "wall_time")
    assert without(read_csv(tmp_path / "b" / "train.csv"), "fps") == without(rows, "fps")
    for x, y in zip(files, sorted((tmp_path / "b" / "replay").glob("*.npz"))):
        with np.load(x) as ex, np.load(y) as ey:
            for k in ex.files:
                np.testing.assert_array_equal(ex[k], ey[k])
