"""MetaWorldEnv: determinism per (seed, episode seed), layouts, episode length, rendering."""

from __future__ import annotations

import math

import numpy as np
import pytest

from priorzoo.envs import MetaWorldEnv
from priorzoo.errors import UsageError
from priorzoo.tasks import PAPER_TASKS, get_task, list_tasks

ACTIONS = np.random.default_rng(123).uniform(-1, 1, (70, 4)).astype(np.float32)


def rollout(env, episode_seed, render=False):
    s = env.reset(episode_seed)
    states, rewards, succ, frames = [s.state], [], [], [s.frame] if render else []
    i = 0
    while not s.last:
        s = env.step(ACTIONS[i])
        i += 1
        states.append(s.state)
        rewards.append(s.reward)
        succ.append(s.success)
        if render:
            frames.append(s.frame)
    return np.stack(states), np.array(rewards), np.array(succ), frames


def layout_of(env, episode_seed):
    """Object and goal positions at reset (state[4:7] object, state[36:39] goal)."""
    s = env.reset(episode_seed)
    return np.concatenate([s.state[4:7], s.state[36:39]])


@pytest.mark.parametrize("layout", ["random", "fixed"])
def test_same_seeds_bitwise_identical(task, layout):
    a = MetaWorldEnv(task, seed=5, layout=layout)
    b = MetaWorldEnv(task, seed=5, layout=layout)
    ra = rollout(a, 11)
    # b first plays another episode: history must not matter (evaluation between training episodes)
    rollout(b, 12)
    rb = rollout(b, 11)
    for x, y in zip(ra[:3], rb[:3]):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    assert ra[0].dtype == np.float32 and ra[0].shape[1] == 39
    # and a rerun of the same episode in the same env
    rc = rollout(a, 11)
    np.testing.assert_array_equal(ra[0], rc[0])
    a.close()
    b.close()


def test_random_layout_differs_per_episode_seed(task):
    env = MetaWorldEnv(task, seed=5, layout="random")
    layouts = [layout_of(env, s) for s in range(4)]
    for i in range(4):
        for j in range(i + 1, 4):
            assert not np.allclose(layouts[i], layouts[j]), (i, j)
    np.testing.assert_array_equal(layout_of(env, 2), layouts[2])
    env.close()


def test_fixed_layout_same_for_every_episode(task):
    env = MetaWorldEnv(task, seed=5, layout="fixed")
    layouts = [layout_of(env, s) for s in range(4)]
    for lay in layouts[1:]:
        np.testing.assert_array_equal(lay, layouts[0])
    other = MetaWorldEnv(task, seed=6, layout="fixed")
    assert not np.allclose(layout_of(other, 0), layouts[0]), "fixed layout should depend on the run seed"
    env.close()
    other.close()


def test_unknown_layout(task):
    with pytest.raises(UsageError, match="layout"):
        MetaWorldEnv(task, seed=0, layout="shuffled")


@pytest.mark.parametrize("name,repeat", [("drawer-close", 1), ("drawer-close", 2), ("drawer-close", 3),
                                         ("drawer-close", 4), ("bin-picking", 2)])
def test_episode_length(name, repeat):
    task = get_task(name)
    env = MetaWorldEnv(task, seed=0, action_repeat=repeat)
    assert env.steps_per_episode == math.ceil(task.horizon / repeat)
    s = env.reset(0)
    steps = 0
    while not s.last:
        s = env.step(np.zeros(4))
        steps += 1
        assert steps <= env.steps_per_episode
    assert steps == env.steps_per_episode
    assert env.unwrapped.curr_path_length == task.horizon  # the frames add up to the horizon
    env.close()


def test_success_is_any_substep(task):
    """An agent step reports success if any repeated sub-step succeeded (flag is not sticky)."""
    from priorzoo.priors import build_prior

    env1 = MetaWorldEnv(task, seed=3, action_repeat=1)
    env2 = MetaWorldEnv(task, seed=3, action_repeat=2)
    expert = build_prior("policy=expert", task, 0)
    s = env1.reset(0)
    actions, succ1 = [], []
    while not s.last:
        a = expert({"state": s.state[None]})[0]
        actions.append(a)
        s = env1.step(a)
        succ1.append(s.success)
    # replay the same frame-level actions pairwise through action repeat 2 (first action of each pair)
    s = env2.reset(0)
    s1 = env1.reset(0)
    succ_sub = []
    k = 0
    while not s.last:
        a = actions[min(k, len(actions) - 1)]
        s = env2.step(a)
        r = []
        for _ in range(2):
            if s1.last:
                break
            s1 = env1.step(a)
            r.append(s1.success)
        succ_sub.append((s.success, max(r)))
        k += 2
    for got, want in succ_sub:
        assert got == want
    assert any(got == 1.0 for got, _ in succ_sub), "the replayed expert should succeed somewhere"
    assert len(succ_sub) == env2.steps_per_episode
    env1.close()
    env2.close()


def test_frames(render_env):
    s = render_env.reset(0)
    f = s.frame
    assert f.shape == (3, 84, 84) and f.dtype == np.uint8
    assert f.max() > 0 and f.std() > 5, "frame is blank"
    assert f.flags["C_CONTIGUOUS"]
    states, _, _, frames = rollout(render_env, 0, render=True)
    assert len(frames) == render_env.steps_per_episode + 1
    assert all(fr.shape == (3, 84, 84) and fr.dtype == np.uint8 and fr.max() > 0 for fr in frames)
    np.testing.assert_array_equal(frames[0], f)  # same episode seed -> same first frame
    assert not np.array_equal(frames[0], frames[-1]), "the arm moved, the picture should change"
    # rendering does not change the dynamics
    plain = MetaWorldEnv(render_env.task, seed=0)
    np.testing.assert_array_equal(rollout(plain, 0)[0], states)
    plain.close()


def test_frames_deterministic(render_env):
    a = rollout(render_env, 4, render=True)[3]
    b = rollout(render_env, 4, render=True)[3]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("name,size", [("drawer-open", 84), ("hammer", 168)])  # cameras corner, corner3
def test_arm_keypoints_are_where_the_frame_shows_the_arm(name, size):
    """Each finger pad's keypoint lies on its pixels in the rendered frame (MuJoCo's segmentation
    render, flipped upright as `render` flips it): within a pixel of one of them and 1.5 px of
    their centroid (a body's origin is not its centre), at a few steps of random play, wherever
    at least 3 of its pixels are in view."""
    import mujoco

    env = MetaWorldEnv(get_task(name), seed=0, image_size=size)
    model, data = env.unwrapped.model, env.unwrapped.data
    seg = mujoco.Renderer(model, size, size)
    seg.enable_segmentation_rendering()
    pads = [(k, model.body(name).id) for k, name in enumerate(env.arm_bodies) if name in ("leftpad", "rightpad")]
    checked = 0
    env.reset(0)
    try:
        for action in ACTIONS[:12:3]:
            for _ in range(3):
                env.step(action)
            points = env.arm_keypoints()
            assert points.shape == (17, 2) and points.dtype == np.float32
            seg.update_scene(data, camera=env.camera)
            ids = seg.render()[::-1, :, 0]  # geom ids per pixel, upright
            for k, body in pads:
                rows, cols = np.nonzero(np.isin(ids, np.flatnonzero(model.geom_bodyid == body)))
                if len(rows) < 3:  # hidden behind the other finger
                    continue
                gap = np.hypot(cols - points[k, 0], rows - points[k, 1]).min()
                assert gap <= 1.0, f"keypoint {points[k]} is {gap:.1f} px from its pad's nearest pixel"
                np.testing.assert_allclose(points[k], [cols.mean(), rows.mean()], atol=1.5)
                checked += 1
    finally:
        seg.close()
        env.close()
    assert checked >= 4


def test_render_without_renderer(task):
    env = MetaWorldEnv(task, seed=0)
    assert not env.renders and env.reset(0).frame is None
    env.close()


def test_unknown_camera(task):
    with pytest.raises(UsageError) as info:
        MetaWorldEnv(task, seed=0, render=True, camera="cornr")
    msg = str(info.value)
    assert "cornr" in msg and "corner" in msg and "\n" not in msg


def test_task_suite():
    paper = list_tasks(paper_only=True)
    assert [t.name for t in paper] == sorted(PAPER_TASKS) and len(paper) == 8
    assert all(t.paper and t.env_id == f"{t.name}-v3" for t in paper)
    assert get_task("bin-picking").horizon == 175 and get_task("button-press-topdown").horizon == 175
    assert get_task("drawer-open").horizon == 125 and get_task("hammer").camera == "corner3"
    assert get_task("drawer-open-v3").name == "drawer-open"
    other = get_task("reach")
    assert not other.paper and other.horizon == 125
    with pytest.raises(UsageError, match="did you mean 'drawer-open'"):
        get_task("drawer-opn")
