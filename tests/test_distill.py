"""The learned-prior pipelines (priorzoo.distill) end to end on tiny data, and the shipped checkpoints."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import ROOT, one_line_error, subprocess_env

from priorzoo.cards import check_cards
from priorzoo.checkpoint import find_checkpoints, read_config
from priorzoo.distill.data import EpisodeRecord, load_episodes, replay_arm_keypoints, split_episodes
from priorzoo.distill.idm import (
    IDMSettings,
    SegmentBatches,
    WindowBatches,
    action_errors,
    evaluate_idm,
    idm_loss,
    keypoint_idm_loss,
    label_actions,
    load_idm,
    run_idm,
    window_indices,
)
from priorzoo.distill.indomain_vip import VIPSettings, run_vip, vip_loss
from priorzoo.distill.opening import (
    OPENING,
    THRESHOLDS,
    OpeningSettings,
    PatchBatches,
    calibrate,
    crop_patches,
    gripper_from_opening,
    label_with_opening,
    load_opening,
    opening_loss,
    read_openings,
    rule_departures,
    run_opening,
)
from priorzoo.distill.policy import PolicySettings, run_policy
from priorzoo.distill.progress import ProgressBatches, ProgressSettings, progress_loss, run_progress
from priorzoo.distill.report import LEARNED, write_quality_report
from priorzoo.distill.success import SuccessSettings, choose_threshold, error_rates, run_success
from priorzoo.distill.training import FitSettings, fit, predict
from priorzoo.distill.videos import load_videos
from priorzoo.errors import UsageError
from priorzoo.nets import (
    CROP,
    DownsampleModel,
    GoalEmbedding,
    InverseDynamics,
    KeypointIDM,
    OpeningReader,
    build_network,
    shifted_views,
    soft_argmax,
)
from priorzoo.paths import SHIPPED_DIR
from priorzoo.priors import build_prior
from priorzoo.tasks import get_task

TASKS = ("drawer-close", "button-press-topdown")
TINY = dict(epochs=1, val_fraction=0.5)  # one step each: the pipelines, not the learning


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory) -> Path:
    """2 tasks x (2 noisy-expert + 1 random) episodes, rendered in a process of their own (one GL
    context per process)."""
    out = tmp_path_factory.mktemp("distill") / "data"
    cmd = [sys.executable, "-m", "priorzoo.distill.cli", "data", "--out", str(out), "--tasks", ",".join(TASKS),
           "--noisy", "2", "--random", "1"]  # fmt: skip
    done = subprocess.run(cmd, cwd=ROOT, env=subprocess_env(), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return out


@pytest.fixture(scope="module")
def tiny_idm(tiny_data, tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("idm")
    return run_idm(IDMSettings(data=tiny_data, out=base / "idm", work=base / "work", **TINY), progress=False)


def test_data_layout_and_determinism(tiny_data):
    episodes = load_episodes(tiny_data)
    assert [(e.task, e.source, e.index) for e in episodes] == [
        (t, s, i) for t in TASKS for s, n in (("noisy", 2), ("random", 1)) for i in range(n)]  # fmt: skip
    for ep in episodes:
        assert ep.frames.dtype == np.uint8 and ep.frames.shape == (ep.steps + 1, 3, 84, 84)
        assert ep.states.shape == (ep.steps + 1, 39) and ep.actions.shape == (ep.steps, 4)
        assert ep.success.shape == (ep.steps + 1,) and np.abs(ep.actions).max() <= 1
        assert ep.steps == -(-get_task(ep.task).horizon // 2)
    assert any(ep.success.max() > 0.5 for ep in episodes if ep.source == "noisy")
    manifest = json.loads((tiny_data / "data.json").read_text())
    assert manifest["command"].startswith("priorzoo distill data ") and manifest["noisy"] == 2
    train, val = split_episodes(episodes, 0.5)
    assert {(e.task, e.source) for e in val} == {(t, "noisy") for t in TASKS}  # a lone random episode stays in train
    # the same settings again: nothing to do; other settings in the same folder are refused
    from priorzoo.distill.data import DataSettings, render_dataset

    render_dataset(DataSettings(out=tiny_data, tasks=TASKS, noisy=2, random=1), progress=False)
    with pytest.raises(UsageError, match="other settings"):
        render_dataset(DataSettings(out=tiny_data, tasks=TASKS, noisy=2, random=1, noise=0.1), progress=False)


def test_idm_checkpoint(tiny_idm):
    model, config = load_idm(tiny_idm)
    assert isinstance(model, InverseDynamics) and config["tasks"] == list(TASKS)
    m = config["metrics"]
    assert {"val_mse", "val_chance_mse", "val_mae_gripper"} <= set(m)
    dims = ("x", "y", "z", "gripper")
    assert np.mean([m[f"val_mse_{d}"] for d in dims]) == pytest.approx(m["val_mse"])
    chance = [m[f"val_mse_{d}"] / m[f"val_mse_over_chance_{d}"] for d in dims]  # per-dimension chance MSEs
    assert np.mean(chance) == pytest.approx(m["val_chance_mse"])
    cmd = config["train_command"]
    assert cmd.startswith("priorzoo distill data ") and " && priorzoo distill idm " in cmd and "--epochs 1" in cmd
    assert sorted(p.name for p in tiny_idm.iterdir()) == ["README.md", "config.json", "model.safetensors"]


def test_measure_only_keeps_the_weights_of_the_same_training(tiny_data, tiny_idm):
    weights = (tiny_idm / "model.safetensors").read_bytes()
    before = read_config(tiny_idm)
    settings = IDMSettings(data=tiny_data, out=tiny_idm, work=tiny_idm.parent / "elsewhere", **TINY)
    assert run_idm(settings, progress=False, measure_only=True) == tiny_idm
    after = read_config(tiny_idm)
    assert (tiny_idm / "model.safetensors").read_bytes() == weights
    assert after["metrics"] == before["metrics"] and after["training"]["steps"] == before["training"]["steps"]
    with pytest.raises(UsageError, match=r"trained otherwise \(epochs: 1 there, 2 here\)"):
        run_idm(IDMSettings(data=tiny_data, out=tiny_idm, epochs=2, val_fraction=0.5), measure_only=True)
    with pytest.raises(UsageError, match="--test-shift 1: accepted: 0, or .* with --keypoints"):
        run_idm(IDMSettings(data=tiny_data, out=tiny_idm, test_shift=1, **TINY), measure_only=True)


def test_policy_success_vip_load_through_the_registry(tiny_data, tiny_idm, tmp_path, render_env, monkeypatch):
    monkeypatch.setenv("PRIORZOO_CACHE", str(tmp_path / "cache"))
    policy = run_policy(PolicySettings(videos=tiny_data, idm=tiny_idm, out=tmp_path / "pol", work=tmp_path / "w1",
                                       eval_episodes=0, **TINY), progress=False)  # fmt: skip
    success = run_success(SuccessSettings(data=tiny_data, out=tmp_path / "suc", work=tmp_path / "w2",
                                          eval_episodes=0, **TINY), progress=False)  # fmt: skip
    vip = run_vip(VIPSettings(videos=tiny_data, out=tmp_path / "vip", work=tmp_path / "w3", eval_episodes=0, **TINY),
                  progress=False)  # fmt: skip
    prog = run_progress(ProgressSettings(videos=tiny_data, out=tmp_path / "prog", work=tmp_path / "w4", eval_episodes=0,
                                         batch_size=16, **TINY), progress=False)  # fmt: skip
    task = get_task("drawer-close")
    frames = load_episodes(tiny_data, tasks=["drawer-close"])[0].frames[:5]
    obs = {"frame": frames, "state": np.zeros((5, 39), np.float32), "success": np.zeros(5, np.float32)}
    for spec in (f"policy=distilled@{policy}", f"policy=discretized-20:distilled@{policy}"):
        actions = build_prior(spec, task, seed=0)(obs)
        assert actions.shape == (5, 4) and actions.dtype == np.float32 and np.abs(actions).max() <= 1
    flags = build_prior(f"success=classifier@{success}", task, seed=0)(obs)
    assert flags.shape == (5,) and set(np.unique(flags)) <= {0.0, 1.0}
    for spec in (f"value=vip-indomain@{vip}", f"value=progress@{prog}"):
        value = build_prior(spec, task, seed=0)
        value.begin_episode(render_env, episode_seed=3)
        v = value(obs)
        assert v.shape == (5,) and np.all(v <= 0)
    for folder, name, step in ((policy, "distilled", "policy"), (success, "classifier", "success"),
                               (vip, "vip-indomain", "vip"), (prog, "progress", "progress")):  # fmt: skip
        config = read_config(folder)
        assert config["name"] == name and config["tasks"] == list(TASKS)
        cmd = config["train_command"]
        assert cmd.startswith("priorzoo distill data ") and f" && priorzoo distill {step} " in cmd
    assert "priorzoo distill idm " in read_config(policy)["train_command"]  # the labeller's recipe is part of it
    assert 0 < read_config(success)["arch"]["threshold"] < 1
    report = write_quality_report(tmp_path, tmp_path / "none.csv", tmp_path / "quality.md").read_text()
    assert all(f"`{f.name}`" in report for f in (policy, success, vip, prog)) and "priorzoo distill vip " in report
    with pytest.raises(UsageError, match="trained for"):
        build_prior(f"policy=distilled@{policy}", get_task("door-open"), seed=0)
    with pytest.raises(UsageError, match="not a policy prior"):
        build_prior(f"policy=distilled@{tiny_idm}", task, seed=0)
    config = read_config(policy)  # weights that do not fit the architecture the config names: refused
    (policy / "config.json").write_text(json.dumps({**config, "arch": {**config["arch"], "channels": 16}}))
    with pytest.raises(UsageError, match="does not match its architecture"):
        build_prior(f"policy=distilled@{policy}", task, seed=0)


def test_policy_on_recorded_actions_of_successful_videos(tiny_data, tmp_path):
    """The pipeline's upper bound: the videos' own actions as labels (no IDM read), and only the
    videos that succeed; a folder whose videos have no actions is refused in one line."""
    import cv2

    data = tmp_path / "data"
    shutil.copytree(tiny_data, data)
    failed = data / TASKS[0] / "noisy-0000.npz"  # this copy's first video fails
    with np.load(failed) as f:
        record = dict(f)
    np.savez_compressed(failed, **{**record, "success": np.zeros_like(record["success"])})
    succeeded = [ep for ep in load_episodes(data, sources=("noisy",)) if ep.success.max() > 0.5]
    assert 0 < len(succeeded) < 2 * len(TASKS)
    out = run_policy(PolicySettings(videos=data, idm=tmp_path / "no-idm-read", out=tmp_path / "pol",
                                    work=tmp_path / "w", labels="true", successful_only=True, eval_episodes=0,
                                    readout="keypoints", **TINY), progress=False)  # fmt: skip
    config = read_config(out)
    assert config["training"]["videos"] == len(succeeded) and config["training"]["labels"] == "true"
    about = config["description"]
    assert "that reach success, labelled with their recorded actions" in about and "upper bound" in about
    # the soft-argmax readout is in the arch, so the prior is rebuilt with it (weights loaded strictly)
    assert config["arch"]["readout"] == "keypoints" and "soft-argmax" in about
    prior = build_prior(f"policy=distilled@{out}", get_task(TASKS[0]), seed=0)
    assert prior.net.downsample.readout == "keypoints"
    assert prior.outputs({"frame": succeeded[0].frames[:2]}).shape == (2, 4)  # channels_last inference too
    assert "distill idm" not in config["train_command"] and "label_mse" not in config["metrics"]
    for episode in data.glob("*/noisy-*.npz"):  # none succeeds now: refused in one line
        with np.load(episode) as f:
            record = dict(f)
        np.savez_compressed(episode, **{**record, "success": np.zeros_like(record["success"])})
    with pytest.raises(UsageError, match=r"--successful-only: none of the \d+ videos in .* reaches success"):
        run_policy(PolicySettings(videos=data, out=tmp_path / "pol0", work=tmp_path / "w0", labels="true",
                                  successful_only=True, eval_episodes=0, **TINY), progress=False)  # fmt: skip
    frames = tmp_path / "videos" / TASKS[0] / "v0"
    frames.mkdir(parents=True)
    for i, frame in enumerate(succeeded[0].frames[:3]):
        cv2.imwrite(str(frames / f"{i:03d}.png"), frame.transpose(1, 2, 0)[..., ::-1])
    with pytest.raises(UsageError, match="--labels true: 1 videos in .* have no recorded actions"):
        run_policy(PolicySettings(videos=tmp_path / "videos", out=tmp_path / "pol2", work=tmp_path / "w2",
                                  labels="true", eval_episodes=0, **TINY), progress=False)  # fmt: skip


def test_soft_argmax_returns_where_each_plane_peaks():
    maps = torch.zeros(2, 3, 21, 21)
    peaks = [[(0, 0), (20, 10), (5, 15)], [(10, 10), (20, 20), (0, 20)]]  # (column, row) per plane
    for b, planes in enumerate(peaks):
        for c, (col, row) in enumerate(planes):
            maps[b, c, row, col] = 1.0
    points = soft_argmax(maps, torch.full((3,), 4.0)).view(2, 2, 3)  # (B, x | y, C); temperature e^4: sharp
    expected = torch.tensor(peaks, dtype=torch.float32) / 10 - 1  # cells 0..20 -> [-1, 1]
    assert torch.allclose(points.transpose(1, 2), expected, atol=0.02)
    flat = soft_argmax(torch.zeros(1, 2, 21, 21), torch.zeros(2))
    assert torch.allclose(flat, torch.zeros(1, 4), atol=1e-6)  # a flat map: the centre


def test_the_paper_readout_keeps_its_keys_and_the_keypoint_readout_adds_positions():
    pool, keypoints = DownsampleModel(3, 8), DownsampleModel(3, 8, "keypoints")
    assert set(keypoints.state_dict()) - set(pool.state_dict()) == {"log_temperature"}
    frames = torch.randint(0, 256, (2, 3, 84, 84), dtype=torch.uint8)
    assert pool(frames).shape == (2, 32) and keypoints(frames).shape == (2, 48) == (2, keypoints.out_dim)
    with pytest.raises(UsageError, match="unknown readout 'max'; accepted: pool, keypoints"):
        DownsampleModel(3, 8, "max")


def synthetic_episodes(n: int, steps: int, seed: int, lag: int = 0) -> list[EpisodeRecord]:
    """A textured image whose colour channel c brightens by 40 * a_c per step (a_3 = 0), `lag`
    steps after the action (as Meta-World's hand trails its action): an inverse dynamics problem
    with a known answer."""
    rng = np.random.default_rng(seed)
    episodes = []
    for e in range(n):
        texture = rng.integers(-30, 31, (3, 84, 84))
        level = rng.uniform(80, 176, 3)
        actions, frames = np.zeros((steps, 4), np.float32), []
        actions[:, :3] = rng.uniform(-1, 1, (steps, 3))
        for t in range(steps + 1):
            frames.append((texture + level[:, None, None]).clip(0, 255).astype(np.uint8))
            if lag <= t < steps:  # the change between frames t and t + 1 is a_{t - lag}
                a = actions[t - lag, :3]
                a[:] = np.where((level + 40 * a < 40) | (level + 40 * a > 215), -a, a)  # stay in range
                level = level + 40 * a
        episodes.append(EpisodeRecord("synthetic", "noisy", e, np.stack(frames), np.zeros((steps + 1, 39), np.float32),
                                      actions, np.zeros(steps + 1, np.float32)))  # fmt: skip
    return episodes


def train_synthetic(work: Path, stop_after: int | None = None) -> tuple[InverseDynamics, object]:
    torch.manual_seed(0)
    model = InverseDynamics(8)  # fewer planes than any shipped size: the loop, not the capacity, is tested
    settings = FitSettings(epochs=6, lr=1e-2, batch_size=32)
    result = fit(model, WindowBatches(synthetic_episodes(8, 32, 0), shift=2), idm_loss, settings, work,
                 label="synthetic", fingerprint={"test": 1}, stop_after=stop_after, progress=False)  # fmt: skip
    return model, result


def test_idm_learns_a_synthetic_mapping_and_resumes_exactly(tmp_path):
    model, result = train_synthetic(tmp_path / "a")
    assert result.finished and result.steps == 48
    train, val = synthetic_episodes(8, 32, 0), synthetic_episodes(2, 32, 1)
    truth = np.concatenate([ep.actions for ep in val])
    chance = float(np.mean((truth - np.concatenate([ep.actions for ep in train]).mean(0)) ** 2))
    mse = action_errors(np.concatenate([label_actions(model, ep.frames) for ep in val]), truth)["mse"]
    assert mse < 0.7 * chance, (mse, chance)

    _, partial = train_synthetic(tmp_path / "b", stop_after=20)  # interrupted: 20 of 48 steps, state saved
    assert not partial.finished and partial.steps == 20
    resumed, rest = train_synthetic(tmp_path / "b")  # the rerun continues from step 20 ...
    assert rest.finished and rest.steps == 48 and len(rest.epoch_losses) == 6
    for (k, a), b in zip(model.state_dict().items(), resumed.state_dict().values()):  # ... to the same weights
        assert torch.equal(a, b), k
    assert rest.epoch_losses == result.epoch_losses
    with pytest.raises(UsageError, match="other settings"):  # another learning rate: not this training
        fit(InverseDynamics(8), WindowBatches(synthetic_episodes(8, 32, 0), 0), idm_loss,
            FitSettings(epochs=6, lr=1e-3, batch_size=32), tmp_path / "b", label="x",
            fingerprint={"test": 1})  # fmt: skip


def test_window_indices_clip_to_the_episode():
    assert window_indices(3, 2).tolist() == [[0, 1], [1, 2], [2, 3]]
    assert window_indices(3, 4).tolist() == [[0, 0, 1, 2], [0, 1, 2, 3], [1, 2, 3, 3]]
    with pytest.raises(UsageError) as e:
        InverseDynamics(8, window=3)
    one_line_error(e, "window of 3 frames", "an even number >= 2")
    assert build_network({"network": "idm", "channels": 8}).window == 2  # checkpoints made before windows
    assert build_network({"network": "idm", "channels": 8, "window": 4}).window == 4


def test_a_window_reads_actions_that_show_a_step_late(tmp_path):
    """When a_t moves the image only between o_{t+1} and o_{t+2}, (o_t, o_{t+1}) holds nothing of
    it; a 4-frame window (o_{t-1} .. o_{t+2}) does."""
    train, val = synthetic_episodes(8, 32, 0, lag=1), synthetic_episodes(2, 32, 1, lag=1)
    truth = np.concatenate([ep.actions for ep in val])
    chance = float(np.mean((truth - np.concatenate([ep.actions for ep in train]).mean(0)) ** 2))
    mse = {}
    for window in (2, 4):
        torch.manual_seed(0)
        model = InverseDynamics(8, window)
        fit(model, WindowBatches(train, 2, window), idm_loss, FitSettings(epochs=12, lr=3e-3, batch_size=32),
            tmp_path / f"w{window}", label="lag", fingerprint={"window": window}, progress=False)  # fmt: skip
        mse[window] = action_errors(np.concatenate([label_actions(model, ep.frames) for ep in val]), truth)["mse"]
    assert mse[4] < 0.6 * chance and mse[2] > 0.9 * chance, (mse, chance)


def moving_dots(n: int, steps: int, seed: int) -> tuple[list[EpisodeRecord], list[np.ndarray]]:
    """Two dots on a dark textured image, a red one and a green one (so that each has its own
    heatmap), at (column, row) p_k; between frames t + 1 and t + 2 both move by 1.5 px x (a_t's
    x, y) (a step late, as Meta-World's hand trails its action), drawn with sub-pixel precision:
    an inverse dynamics problem read from positions, with the positions given."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:84, 0:84]
    episodes, points = [], []
    for e in range(n):
        texture = rng.integers(0, 40, (3, 84, 84))
        actions = np.zeros((steps, 4), np.float32)
        actions[:, :2] = rng.uniform(-1, 1, (steps, 2))
        p = rng.uniform(25, 59, (2, 2))
        frames, where = [], []
        for t in range(steps + 1):
            glow = np.zeros((3, 84, 84))
            for k, (c, r) in enumerate(p):
                glow[k] = np.exp(-((cols - c) ** 2 + (rows - r) ** 2) / 4.0)
            frames.append((texture + 200 * glow).clip(0, 255).astype(np.uint8))
            where.append(p.copy())
            if 1 <= t < steps:
                step = 1.5 * actions[t - 1, :2]
                step = np.where((p + step < 10).any(0) | (p + step > 74).any(0), -step, step)
                actions[t - 1, :2] = step / 1.5
                p = p + step
        episodes.append(EpisodeRecord("synthetic", "random", e, np.stack(frames), np.zeros((steps + 1, 39), np.float32),
                                      actions, np.zeros(steps + 1, np.float32)))  # fmt: skip
        points.append(np.array(where, np.float32))
    return episodes, points


def test_keypoint_idm_locates_the_dots_and_reads_their_motion(tmp_path):
    """Trained on the dots' positions and the actions, the KeypointIDM finds the dots to well
    under a pixel in held-out frames and reads a_t's x and y from their motion; labelling a video
    (each frame located once) gives what its windows give."""
    train, train_points = moving_dots(6, 32, 0)
    val, val_points = moving_dots(2, 32, 1)
    torch.manual_seed(0)
    model = KeypointIDM(8, 2, window=4)
    fit(model, SegmentBatches(train, train_points, shift=2, window=4), keypoint_idm_loss,
        FitSettings(epochs=6, lr=3e-3, batch_size=6), tmp_path, label="dots", fingerprint={}, progress=False)  # fmt: skip
    metrics = evaluate_idm(model, train, val, val_points)
    assert metrics["val_keypoint_rms_px"] < 0.5, metrics
    truth = np.concatenate([ep.actions for ep in val])[:, :2]
    chance = np.mean((truth - np.concatenate([ep.actions for ep in train])[:, :2].mean(0)) ** 2, 0)
    labels = np.concatenate([label_actions(model, ep.frames) for ep in val])
    assert (np.mean((labels[:, :2] - truth) ** 2, 0) < 0.3 * chance).all()
    frames = val[0].frames
    via_windows = predict(model, frames[window_indices(len(frames) - 1, 4)].reshape(-1, 12, 84, 84))
    np.testing.assert_allclose(label_actions(model, frames), via_windows, atol=1e-5)
    built = build_network({"network": "idm", "channels": 8, "window": 4, "keypoints": 2})
    assert isinstance(built, KeypointIDM) and built.keypoints == 2 and built.test_shift == 0
    # test-time shifts: labelling and the windows both locate over the 5 views; the dots stay found
    model.test_shift = 1
    shifted = evaluate_idm(model, train, val, val_points)
    assert shifted["val_keypoint_rms_px"] < 0.5 and shifted["val_mse"] != metrics["val_mse"], (shifted, metrics)
    via_windows = predict(model, frames[window_indices(len(frames) - 1, 4)].reshape(-1, 12, 84, 84))
    np.testing.assert_allclose(label_actions(model, frames), via_windows, atol=1e-5)
    assert build_network({"network": "idm", "channels": 8, "window": 4, "keypoints": 2, "test_shift": 1}).test_shift == 1


def test_shifted_views_move_a_frame_along_each_axis():
    frames = torch.zeros(1, 3, 84, 84, dtype=torch.uint8)
    frames[0, :, 40, 30] = 255
    moves = set()
    for view in shifted_views(frames, 2):
        row, col = divmod(int(view[0, 0].argmax()), 84)
        moves.add((col - 30, row - 40))
    assert moves == {(0, 0), (2, 0), (-2, 0), (0, 2), (0, -2)}


def test_segment_batches_move_the_keypoints_with_the_shift():
    """A shifted segment's dots are where its shifted keypoints say, in every frame, and its
    actions are those of the transitions whose window lies inside it."""
    episodes, points = moving_dots(2, 30, 3)
    batches = SegmentBatches(episodes, points, shift=4, window=4)
    assert batches.size == 2 * (31 - 16 + 1)
    frames, where, actions = batches.batch(np.array([0, 17, 20]), np.random.default_rng(0))
    assert frames.shape == (3, 16, 3, 84, 84) and where.shape == (3, 16, 2, 2) and actions.shape == (3, 13, 4)
    for b in range(3):
        for t in (0, 9, 15):
            for k, (c, r) in enumerate(where[b, t].numpy()):
                ci, ri = int(round(c)), int(round(r))
                if 2 <= ci < 82 and 2 <= ri < 82:  # not pushed off the edge by the shift
                    assert frames[b, t, k, ri, ci] > 150, (b, t, k, c, r)
    # segment 17 is episode 1's second: frames 1..16, transitions 2..14 (window o_{t-1} .. o_{t+2})
    np.testing.assert_array_equal(actions[1].numpy(), episodes[1].actions[2:15])
    with pytest.raises(UsageError, match="16-frame segments"):
        SegmentBatches(*moving_dots(1, 10, 0), shift=0, window=4)


def test_a_patch_is_centred_on_the_nearest_pixel_and_replicates_the_border():
    frames = np.zeros((2, 3, 84, 84), np.uint8)
    frames[0, :, 30, 50] = 255  # (column 50, row 30)
    frames[1, 0, 0, :] = 200  # the top row, red
    patches = crop_patches(frames, np.array([[50.3, 29.6], [40.0, 0.0]]))
    assert patches.shape == (2, 3, CROP, CROP)
    assert np.argwhere(patches[0, 0] == 255).tolist() == [[CROP // 2, CROP // 2]]
    assert (patches[1, 0, : CROP // 2 + 1] == 200).all() and (patches[1, 0, CROP // 2 + 1 :] == 0).all()


def test_the_gripper_rule_and_where_it_departs():
    """Close where the opening after the transition is below the threshold; departures are
    closes before the first close the truth shows, and opens after it, per video."""
    np.testing.assert_array_equal(gripper_from_opening(np.array([1.0, 0.96, 0.95, 0.5, 1.0]), 0.95), [-1, -1, 1, -1])
    truth = np.array([-1, -1, 1, 1, -1, 1, 1], np.float32)  # videos of 4 and 3 transitions
    read = np.array([1, -1, 1, -1, -1, 1, 1], np.float32)
    assert rule_departures(truth, read, [4, 3]) == dict(early=1, approach=2 + 1, late=1, after=2 + 2)
    read_open = np.array([0.99, 0.97, 0.91, 0.5])
    assert calibrate(read_open, np.array([1.0, 1.0, 0.9, 0.5])) == 0.95
    assert calibrate(read_open, np.array([1.0, 1.0, 1.0, 0.5])) == 0.9  # 0.91 counts as open only below 0.95


def pad_gaps(n: int, steps: int, seed: int) -> tuple[list[EpisodeRecord], list[np.ndarray]]:
    """Two bright dots ("pads") on a dark textured image, 1.5 + 4.5 x opening px apart around a
    centre that wanders, the opening in state[3]: what the reader has to read, with the pads'
    positions given (as the sim gives them)."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:84, 0:84]
    episodes, points = [], []
    for e in range(n):
        opening = rng.uniform(0.3, 1.0, steps + 1).astype(np.float32)
        centre = rng.uniform(25, 59, 2) + np.cumsum(rng.normal(0, 0.7, (steps + 1, 2)), 0)
        frames, where = [], []
        for t in range(steps + 1):
            half = (1.5 + 4.5 * opening[t]) / 2
            pads = np.array([centre[t] + [half, 0.0], centre[t] - [half, 0.0]])
            glow = sum(np.exp(-((cols - c) ** 2 + (rows - r) ** 2) / 1.0) for c, r in pads)
            frames.append((rng.integers(0, 40, (3, 84, 84)) + 200 * glow[None]).clip(0, 255).astype(np.uint8))
            where.append(pads)
        states = np.zeros((steps + 1, 39), np.float32)
        states[:, OPENING] = opening
        episodes.append(EpisodeRecord("synthetic", "random", e, np.stack(frames), states,
                                      np.zeros((steps, 4), np.float32), np.zeros(steps + 1, np.float32)))  # fmt: skip
        points.append(np.array(where, np.float32))
    return episodes, points


def test_opening_reader_reads_how_far_apart_the_pads_are(tmp_path):
    """Trained on patches around the pads' given positions moved by up to 1 px, the reader reads
    the opening of held-out frames to a fraction of its spread, with the patches centred on
    positions 0.7 px off (a locator's error)."""
    train, train_points = pad_gaps(8, 40, 0)
    val, val_points = pad_gaps(2, 40, 1)
    torch.manual_seed(0)
    model = OpeningReader(8)
    fit(model, PatchBatches(train, train_points, [0, 1], shift=1), opening_loss,
        FitSettings(epochs=16, lr=3e-3, batch_size=16), tmp_path, label="gaps", fingerprint={}, progress=False)  # fmt: skip
    truth = np.concatenate([ep.states[:, OPENING] for ep in val])
    off = [p + np.random.default_rng(2).normal(0, 0.5, p.shape[:1] + (1, 2)) for p in val_points]
    read = np.concatenate([read_openings(model, [0, 1], ep.frames, p) for ep, p in zip(val, off)])
    rms = np.sqrt(np.mean((read - truth) ** 2))
    assert rms < 0.35 * truth.std(), (rms, truth.std())
    assert isinstance(build_network({"network": "opening", "channels": 8}), OpeningReader)


def test_opening_reader_pipeline_relabels_the_distilled_policys_gripper(tiny_data, tiny_idm, tmp_path):
    """`distill opening` on tiny data, measured where the shipped keypoint IDM locates the pads,
    and `distill policy --opening` taking its gripper labels from it; an IDM that locates nothing,
    and --opening with the true actions, are refused before any work."""
    locator = SHIPPED_DIR / "idm-keypoints-cpu"
    settings = OpeningSettings(data=tiny_data, idm=locator, out=tmp_path / "opening", work=tmp_path / "w", size="small",
                               **TINY)  # fmt: skip
    reader_dir = run_opening(settings, progress=False)
    reader, config = load_opening(reader_dir)
    assert config["arch"]["pads"] == [11, 13] and config["arch"]["closed_below"] in THRESHOLDS
    m = config["metrics"]
    assert 0 <= m["val_opening_rms"] < 1 and 0 <= m["val_rule_agreement"] <= 1
    assert {"val_noisy_opening_rms", "val_noisy_early_close_rate", "train_rule_agreement"} <= set(m)  # 1 random: trains
    idm, idm_config = load_idm(locator)  # the locator's recipe, then this data's, then the reader's
    steps = config["train_command"].split(" && ")
    assert steps[:-2] == idm_config["train_command"].split(" && ") and steps[-1].startswith("priorzoo distill opening ")
    assert steps[-2] == json.loads((tiny_data / "data.json").read_text())["command"]
    episode = load_episodes(tiny_data)[0]
    labels = label_with_opening(idm, reader, config, episode.frames)
    np.testing.assert_allclose(labels[:, :3], label_actions(idm, episode.frames)[:, :3], atol=1e-6)
    assert set(np.unique(labels[:, 3])) <= {-1.0, 1.0}
    policy = run_policy(PolicySettings(videos=tiny_data, idm=locator, opening=reader_dir, out=tmp_path / "pol",
                                       work=tmp_path / "w2", eval_episodes=0, **TINY), progress=False)  # fmt: skip
    policy_config = read_config(policy)
    assert "priorzoo distill opening " in policy_config["train_command"]
    assert f"the fingers' opening read by {reader_dir}" in policy_config["description"]
    with pytest.raises(UsageError, match="accepted: an IDM trained with --keypoints"):
        run_opening(dataclasses.replace(settings, idm=tiny_idm, out=tmp_path / "o2", work=tmp_path / "w3"))
    with pytest.raises(UsageError, match="with --labels true there are none"):
        run_policy(PolicySettings(videos=tiny_data, opening=reader_dir, labels="true", out=tmp_path / "p2", **TINY))


def test_replayed_keypoints_follow_the_recorded_episodes(tiny_data):
    """The arm's keypoints of a data episode, replayed from its seed and actions, are those of the
    same episode played again by hand; a recorded state that the replay does not reach is refused."""
    from priorzoo.envs import MetaWorldEnv

    episodes = load_episodes(tiny_data)[:2]
    points = replay_arm_keypoints(tiny_data, episodes)
    assert [p.shape for p in points] == [(len(ep.frames), 17, 2) for ep in episodes]
    env = MetaWorldEnv(get_task(episodes[1].task), json.loads((tiny_data / "data.json").read_text())["seed"],
                       layout="random")  # fmt: skip
    env.reset(episodes[1].seed)
    for action in episodes[1].actions[:5]:
        env.step(action)
    np.testing.assert_array_equal(points[1][5], env.arm_keypoints())
    env.close()
    assert np.ptp(points[1], axis=0).max() > 1, "the arm should move in the frame"
    episodes[0].states[3, 0] += 0.01
    with pytest.raises(UsageError, match="another Meta-World"):
        replay_arm_keypoints(tiny_data, episodes[:1])


def test_vip_loss_prefers_embeddings_ordered_by_progress():
    """The VIP objective is lower when distance to the goal shrinks along the video."""
    model = GoalEmbedding(8, 2)
    frames = torch.zeros(4 * 16, 3, 84, 84)

    def loss_for(embeddings: torch.Tensor) -> float:
        model.forward = lambda f: embeddings  # the loss only sees phi's outputs
        return float(vip_loss(model, frames, gamma=0.98))

    start, goal = torch.tensor([10.0, 0.0]), torch.tensor([0.0, 0.0])
    t = torch.rand(16, 1) * 9 + 0.5
    at_t, at_next = torch.cat([10 - t, 0 * t], 1), torch.cat([9 - t, 0 * t], 1)  # one unit closer to the goal
    ordered = torch.stack([start.expand(16, 2), goal.expand(16, 2), at_t, at_next], 1)
    reversed_ = ordered.clone()
    reversed_[:, 3], reversed_[:, 2] = ordered[:, 2], ordered[:, 3]  # the next frame farther from the goal
    assert loss_for(ordered.reshape(-1, 2)) < loss_for(reversed_.reshape(-1, 2))


def test_progress_batches_pair_each_frame_with_its_videos_goal():
    videos = [np.full((n, 3, 84, 84), i, np.uint8) for i, n in enumerate((3, 5))]
    data = ProgressBatches(videos, shift=0)
    frames, goal_index, remaining = data.batch(np.array([0, 2, 3, 6, 7]), np.random.default_rng(0))
    assert len(frames) == 5 + 2  # the two distinct goals once each
    goals = frames[5:][goal_index]
    assert goals[:, 0, 0, 0].tolist() == [0, 0, 1, 1, 1]  # each frame's own video's goal
    np.testing.assert_allclose(remaining, [1.0, 0.0, 1.0, 0.25, 0.0])


def test_progress_loss_is_lowest_when_distance_follows_what_is_left():
    model = GoalEmbedding(8, 2)
    remaining = torch.linspace(1, 0, 10)
    goal_index = torch.zeros(10, dtype=torch.long)

    def loss_for(distances: torch.Tensor) -> float:
        embeddings = torch.cat([torch.stack([distances, 0 * distances], 1), torch.zeros(1, 2)])
        model.forward = lambda f: embeddings  # the loss only sees phi's outputs
        return float(progress_loss(model, torch.zeros(11, 3, 84, 84), goal_index, remaining, scale=4.0))

    assert loss_for(4 * remaining) == pytest.approx(0.0, abs=1e-12)
    assert loss_for(4 * remaining) < loss_for(4 * remaining.flip(0)) and loss_for(4 * remaining) < loss_for(2 * remaining)


def test_threshold_minimises_fp_plus_fn():
    truth = np.array([0] * 90 + [1] * 10, bool)
    prob = np.concatenate([np.linspace(0, 0.3, 90), np.linspace(0.6, 0.9, 10)])
    t = choose_threshold(prob, truth)
    assert 0.3 <= t < 0.6 and choose_threshold(prob, np.zeros(100, bool)) == 0.5


def test_threshold_within_an_fn_budget_has_the_fewest_false_positives():
    """Overlapping classes: an FN budget moves the threshold up, trading misses for fewer false
    positives, as far as the budget allows and no farther."""
    rng = np.random.default_rng(0)
    truth = np.array([0] * 900 + [1] * 100, bool)
    prob = np.clip(np.concatenate([rng.normal(0.3, 0.15, 900), rng.normal(0.7, 0.15, 100)]), 0, 1)
    balanced = choose_threshold(prob, truth)
    for budget in (0.05, 0.2):
        t = choose_threshold(prob, truth, max_fn=budget)
        assert error_rates(prob > t, truth)[1] <= budget < error_rates(prob > t + 0.01, truth)[1]  # the highest
    loose = choose_threshold(prob, truth, max_fn=0.2)
    assert loose > balanced and error_rates(prob > loose, truth)[0] < error_rates(prob > balanced, truth)[0]
    assert choose_threshold(prob, truth, max_fn=0.0) < balanced  # no miss allowed: more false positives


def test_video_folders_png_and_mp4(tmp_path):
    import cv2

    rng = np.random.default_rng(0)
    clip = rng.integers(0, 255, (5, 64, 64, 3), dtype=np.uint8)  # RGB, not 84x84: resized on load
    png = tmp_path / "videos" / "drawer-close" / "v0"
    png.mkdir(parents=True)
    for i in (0, 1, 2, 10, 3):  # numeric names sort numerically: 10 comes last
        cv2.imwrite(str(png / f"{i}.png"), clip[min(i, 4)][..., ::-1])
    mp4 = tmp_path / "videos" / "drawer-close" / "v1.mp4"
    writer = cv2.VideoWriter(str(mp4), cv2.VideoWriter_fourcc(*"mp4v"), 10, (64, 64))
    for frame in clip:
        writer.write(frame[..., ::-1])
    writer.release()
    videos = load_videos(tmp_path / "videos")
    assert [(v.task, v.name, v.frames.shape) for v in videos] == [
        ("drawer-close", "v0", (5, 3, 84, 84)), ("drawer-close", "v1", (5, 3, 84, 84))]  # fmt: skip
    want = cv2.resize(clip[4], (84, 84), interpolation=cv2.INTER_AREA).transpose(2, 0, 1)
    assert np.array_equal(videos[0].frames[-1], want) and videos[0].actions is None
    (tmp_path / "videos" / "not-a-task").mkdir()
    with pytest.raises(UsageError, match="unknown task"):
        load_videos(tmp_path / "videos")


SHIPPED = SHIPPED_DIR


def shipped() -> dict[str, Path]:
    configs = {n: (f, read_config(f)) for n, f in find_checkpoints(SHIPPED).items()}
    return {n: f for n, (f, c) in configs.items() if (c["kind"], c["name"]) in LEARNED}


@pytest.mark.skipif(not shipped(), reason="no learned checkpoints shipped")
def test_shipped_checkpoints_load_and_cards_are_current(render_env, tmp_path, monkeypatch):
    monkeypatch.setenv("PRIORZOO_CACHE", str(tmp_path / "cache"))
    found = shipped()
    assert {read_config(f)["name"] for f in found.values()} == {n for _, n in LEARNED}
    assert sum(p.stat().st_size for f in found.values() for p in f.iterdir()) < 20e6
    problems = [p for p in check_cards(SHIPPED, ROOT / "model_cards") if any(n in p for n in found)]
    assert problems == []
    task = get_task("drawer-close")
    obs = {"frame": np.zeros((2, 3, 84, 84), np.uint8), "state": np.zeros((2, 39), np.float32),
           "success": np.zeros(2, np.float32)}  # fmt: skip
    for name, folder in found.items():
        config = read_config(folder)
        assert config["train_command"].count("priorzoo distill") >= 2 and config["metrics"]
        if config["name"] == "idm":
            assert isinstance(load_idm(folder)[0], KeypointIDM if config["arch"].get("keypoints") else InverseDynamics)
            continue
        if config["name"] == "opening":  # a component too: the labeller of the gripper
            reader, _ = load_opening(folder)
            read = reader(torch.zeros(2, 3, CROP, CROP, dtype=torch.uint8))
            assert read.shape == (2,) and bool(((read >= 0) & (read <= 1)).all())
            continue
        prior = build_prior(f"{config['kind']}={config['name']}@{folder}", task, seed=0)
        if config["kind"] == "value":
            prior.begin_episode(render_env, episode_seed=0)
        assert np.asarray(prior(obs)).shape[0] == 2


def _changed(f, tmp: Path):
    """A value of settings field `f` other than its default (and within its option's range)."""
    default = None if f.default is dataclasses.MISSING else f.default
    if f.name in ("size", "device"):
        return {"size": "small", "device": "cpu"}[f.name]
    if f.name == "sources":
        return ("random",)
    if f.name in ("labels", "readout"):
        return {"labels": "true", "readout": "keypoints"}[f.name]
    if isinstance(default, bool):
        return not default
    if isinstance(default, int):
        return default + 2  # an IDM window stays even
    if isinstance(default, float) or f.name == "max_fn":
        return (default or 0.5) / 2
    return tmp / f.name  # a path


@pytest.mark.parametrize("name, pipeline", [("idm", "priorzoo.distill.idm:run_idm"),
                                            ("opening", "priorzoo.distill.opening:run_opening"),
                                            ("policy", "priorzoo.distill.policy:run_policy"),
                                            ("success", "priorzoo.distill.success:run_success"),
                                            ("vip", "priorzoo.distill.indomain_vip:run_vip"),
                                            ("progress", "priorzoo.distill.progress:run_progress")])  # fmt: skip
def test_a_distill_command_is_made_of_its_settings(name, pipeline, tmp_path, monkeypatch):
    """Each field of a pipeline's settings is an option of its command, with the help its metadata
    gives (so a new option is one field), and the exact command a checkpoint records gives back,
    through the command line, the very settings it was written from."""
    import importlib

    import typer
    from typer.testing import CliRunner

    from priorzoo.distill import cli
    from priorzoo.distill.pipeline import command
    from priorzoo.distill.settings import option_of

    module_name, _, function = pipeline.partition(":")
    module = importlib.import_module(module_name)
    cls = {"idm": IDMSettings, "opening": OpeningSettings, "policy": PolicySettings, "success": SuccessSettings, "vip": VIPSettings,
           "progress": ProgressSettings}[name]
    options = {p.name: p for p in typer.main.get_command(cli.app).commands[name].params}
    fields = dataclasses.fields(cls)
    assert {f.name for f in fields} | {"stop_after", "threads"} <= set(options) - {"help"}
    assert {f.name: options[f.name].help for f in fields} == {f.name: option_of(f).help for f in fields}
    settings = cls(**{f.name: _changed(f, tmp_path) for f in fields})
    calls = []
    monkeypatch.setattr(module, function, lambda s, **kwargs: calls.append((s, kwargs)))
    line = command(name, settings)
    result = CliRunner().invoke(cli.app, [name, *line.split()[3:], "--stop-after", "5"])
    assert result.exit_code == 0, result.output
    assert calls == [(settings, {"stop_after": 5, **({"measure_only": False} if name == "idm" else {})})]
