"""Prior quality meters (priorzoo.priors.quality): each kind of prior measured alone."""

from __future__ import annotations

import math

import numpy as np
import pytest

from priorzoo.errors import UsageError
from priorzoo.priors import ValuePrior, register_prior, registry
from priorzoo.priors.base import SuccessPrior
from priorzoo.priors.quality import COLUMNS, EnvCache, evaluate_prior, load_rows, markdown, quality_table, value_profile

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")  # Meta-World's scripted policies warn


@pytest.fixture(scope="module")
def envs():
    with EnvCache(seed=0) as cache:
        yield cache


@pytest.fixture
def temporary_prior():
    """Register test doubles under unique names; unregister them afterwards."""
    added = []

    def add(kind, name, cls, **options):
        register_prior(kind, name, "test double", **options)(cls)
        added.append((kind, name))

    yield add
    for key in added:
        registry._REGISTRY.pop(key, None)


class ProgressValue(ValuePrior):
    """A hand-made progress-like potential: -(||hand - object|| + ||object - goal||)."""

    needs = frozenset({"state"})
    calls: list[tuple[str, ...]] = []

    def __call__(self, obs):
        s = np.asarray(obs["state"])
        hand, obj, goal = s[:, 0:3], s[:, 4:7], s[:, 36:39]
        type(self).calls.append(tuple(sorted(obs)))
        return -(np.linalg.norm(hand - obj, axis=1) + np.linalg.norm(obj - goal, axis=1))


class ReverseValue(ProgressValue):
    def __call__(self, obs):
        return -super().__call__(obs)


class FrameSuccess(SuccessPrior):
    """Reads frames: checks what it is fed, answers the ground truth."""

    needs = frozenset({"frame", "success"})
    shapes: list[tuple[int, ...]] = []

    def __call__(self, obs):
        frame = np.asarray(obs["frame"])
        assert frame.dtype == np.uint8 and frame.ndim == 4 and frame.shape[1] == 3
        assert len(frame) == len(obs["state"]) == len(obs["success"])
        type(self).shapes.append(frame.shape)
        return np.asarray(obs["success"], np.float32)


def test_expert_policy_succeeds_and_is_its_own_reference(envs):
    row = evaluate_prior("policy=expert", "drawer-close", episodes=5, envs=envs, progress=False)
    assert row["kind"] == "policy" and row["spec"] == "policy=expert" and row["task"] == "drawer-close"
    assert row["success_rate"] >= 0.8
    assert row["action_l2"] == 0.0 and row["action_abs"] == 0.0
    assert row["steps"] == 5 * 63  # 125 frames at action repeat 2
    assert set(row) <= set(COLUMNS)


def test_pure_noise_policy_fails_and_is_far_from_expert(envs):
    row = evaluate_prior("policy=discretized-100", "drawer-open", episodes=4, envs=envs, progress=False)
    assert row["success_rate"] <= 0.25
    assert row["action_l2"] > 0.5 and row["action_abs"] > 0.2
    assert math.isnan(row["first_success_step"]) or row["success_rate"] > 0


def test_episodes_are_reproducible(envs):
    a = evaluate_prior("policy=gaussian-30", "drawer-close", episodes=2, envs=envs, progress=False)
    b = evaluate_prior("policy=gaussian-30", "drawer-close", episodes=2, envs=envs, progress=False)
    c = evaluate_prior("policy=gaussian-30", "drawer-close", episodes=2, seed=1, envs=envs, progress=False)
    assert a["action_l2"] == b["action_l2"] and a["success_rate"] == b["success_rate"]
    assert c["action_l2"] != a["action_l2"]


def test_env_success_prior_is_exact(envs):
    row = evaluate_prior("success=env", "drawer-close", episodes=3, envs=envs, progress=False)
    assert row["fp_rate"] == 0.0 and row["fn_rate"] == 0.0
    assert row["expert_positives"] > 0 and row["random_negatives"] > 0  # both sources were seen
    assert row["frames"] == row["expert_frames"] + row["random_frames"] == 2 * 3 * 64
    assert row["positives"] + row["negatives"] == row["frames"]


def test_noisy_success_prior_has_its_error_rates(envs):
    row = evaluate_prior("success=noisy-20-30", "drawer-close", episodes=6, envs=envs, progress=False)
    for rate, p, n in ((row["fp_rate"], 0.2, row["negatives"]), (row["fn_rate"], 0.3, row["positives"])):
        assert n >= 100
        assert abs(rate - p) < 4 * math.sqrt(p * (1 - p) / n)  # 4 binomial standard errors
    assert row["false_pos"] == row["expert_false_pos"] + row["random_false_pos"]


def test_progress_like_value_correlates_with_progress(envs, temporary_prior):
    temporary_prior("value", "qtest_progress", ProgressValue)
    temporary_prior("value", "qtest_reverse", ReverseValue)
    ProgressValue.calls.clear()
    row = evaluate_prior("value=qtest_progress", "drawer-close", episodes=3, envs=envs, progress=False)
    assert row["kind"] == "value" and row["value_episodes"] >= 2
    assert row["value_spearman"] > 0.5
    assert row["value_goal_above_start"] == 1.0 and row["value_goal"] > row["value_start"]
    assert ProgressValue.calls and all("frame" not in keys for keys in ProgressValue.calls)  # not rendered
    rev = evaluate_prior("value=qtest_reverse", "drawer-close", episodes=3, envs=envs, progress=False)
    assert rev["value_spearman"] == pytest.approx(-row["value_spearman"])
    assert rev["value_goal_above_start"] == 0.0
    # along the noisy-expert episodes the env's dense reward is the yardstick: the hand-made
    # potential follows it, its reverse mirrors it, and the failed ones are counted
    assert row["value_noisy_spearman"] > 0.3
    assert rev["value_noisy_spearman"] == pytest.approx(-row["value_noisy_spearman"])
    assert 0 <= row["value_failed_episodes"] == rev["value_failed_episodes"] <= 3
    assert math.isnan(row["value_failed_spearman"]) == (row["value_failed_episodes"] == 0)


def test_value_profile_follows_the_value_meter_episodes(envs, temporary_prior):
    """The profile walks the value meter's episodes: its first and last columns are the meter's
    start and goal values, its rows its successful episodes; a reversed value mirrors it."""
    temporary_prior("value", "qtest_progress", ProgressValue)
    temporary_prior("value", "qtest_reverse", ReverseValue)
    row = evaluate_prior("value=qtest_progress", "drawer-close", episodes=3, envs=envs, progress=False)
    prof = value_profile("value=qtest_progress", "drawer-close", episodes=3, points=5, envs=envs, progress=False)
    assert list(prof.columns) == ["episode", "steps", "0", "0.25", "0.5", "0.75", "1"]
    assert len(prof) == row["value_episodes"] and (prof.steps >= 2).all()
    assert prof["0"].mean() == pytest.approx(row["value_start"])
    assert prof["1"].mean() == pytest.approx(row["value_goal"])
    assert (prof["1"] > prof["0"]).mean() == row["value_goal_above_start"]
    rev = value_profile("value=qtest_reverse", "drawer-close", episodes=3, points=5, envs=envs, progress=False)
    assert np.allclose(rev.iloc[:, 2:], -prof.iloc[:, 2:]) and rev.episode.tolist() == prof.episode.tolist()
    for spec, points in (("policy=expert", 11), ("value=goal-distance", 1), ("value=none", 11)):
        with pytest.raises(UsageError):
            value_profile(spec, "drawer-close", episodes=1, points=points, envs=envs, progress=False)


def test_frame_reading_prior_gets_rendered_frames(render_env, temporary_prior):
    temporary_prior("success", "qtest_frames", FrameSuccess)
    FrameSuccess.shapes.clear()
    with EnvCache(seed=0, borrowed=[render_env]) as cache:  # the test process's one rendering env
        row = evaluate_prior("success=qtest_frames", "drawer-close", episodes=1, envs=cache, progress=False)
        assert cache._render is None  # nothing of its own was built
    assert render_env.renders  # and the borrowed env was not closed
    assert row["fp_rate"] == 0.0 and row["fn_rate"] == 0.0
    assert FrameSuccess.shapes and all(s[1:] == (3, 84, 84) for s in FrameSuccess.shapes)


def test_bad_specs_are_usage_errors():
    for spec in ("policy=none", "policy=nosuch", "value=oracle"):
        with pytest.raises(UsageError):
            evaluate_prior(spec, "drawer-close", episodes=1, progress=False)
    with pytest.raises(UsageError):
        evaluate_prior("policy=expert", "drawer-close", episodes=0, progress=False)
    with pytest.raises(UsageError):
        evaluate_prior("policy=expert", "no-such-task", episodes=1, progress=False)


def test_table_resumes_from_csv(tmp_path, monkeypatch):
    out = tmp_path / "q.csv"
    specs = ["policy=expert", "success=env"]
    first = quality_table(specs[:1], ["drawer-close"], episodes=1, csv=out, progress=False)
    assert len(first) == 1 and len(load_rows(out)) == 1

    import priorzoo.priors.quality as q

    calls = []
    real = q.evaluate_prior
    monkeypatch.setattr(q, "evaluate_prior", lambda spec, *a, **k: calls.append(spec) or real(spec, *a, **k))
    table = quality_table(specs, ["drawer-close"], episodes=1, csv=out, progress=False)
    assert calls == ["success=env"]  # the expert row was read back, not redone
    assert list(table.spec) == specs and list(table.columns) == COLUMNS
    assert table.loc[0, "action_l2"] == first.loc[0, "action_l2"]
    assert len(load_rows(out)) == 2
    text = markdown(table)
    assert "### policy priors" in text and "### success priors" in text and "fn_rate" in text


def test_filmed_policy_episode_is_the_measured_one(render_env, envs):
    """`film_policy` replays episode 0 of the policy meter, rendered: the same states, actions
    and success as measuring it (a noisy prior: its own RNG restarts), plus a frame per step."""
    from priorzoo.priors import build_prior
    from priorzoo.priors.filming import film_policy
    from priorzoo.priors.quality import quality_seed, rollout
    from priorzoo.tasks import get_task

    task, spec = get_task("drawer-close"), "policy=discretized-50"
    with EnvCache(seed=0, borrowed=[render_env]) as cache:
        filmed = film_policy(spec, task, seed=0, envs=cache)
        with pytest.raises(UsageError, match="only a policy prior acts alone"):
            film_policy("value=goal-distance", task, envs=cache)
    prior = build_prior(spec, task, 0)
    measured = rollout(envs.get(task, render=False), quality_seed(0, 0), lambda o: prior(o)[0], [prior], False)
    np.testing.assert_array_equal(filmed.obs["state"], measured.obs["state"])
    np.testing.assert_array_equal(filmed.actions, measured.actions)
    assert filmed.obs["frame"].shape == (64, 3, 84, 84) and "frame" not in measured.obs


def test_priors_eval_saves_a_video_of_each_policy_prior(tmp_path):
    from conftest import run_cli

    from priorzoo.tracking.video import read_video

    res = run_cli("priors", "eval", "policy=expert", "success=env", "--task", "drawer-close", "--episodes", "1",
                  "--video", str(tmp_path / "v"), timeout=180)  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    assert [p.name for p in (tmp_path / "v").iterdir()] == ["drawer-close-policy-expert.mp4"]  # not the success prior
    assert f"video: {tmp_path / 'v' / 'drawer-close-policy-expert.mp4'}  (solved)" in res.stdout
    frames = read_video(tmp_path / "v" / "drawer-close-policy-expert.mp4")
    assert frames.shape == (64, 168, 168, 3)
    bar = frames[:, -2, 4:-4].astype(float).mean(axis=1)
    assert bar[0, 0] > 150 and bar[-1, 1] > 150  # red at the reset, green once the expert has closed the drawer
