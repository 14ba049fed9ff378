"""The VIP value prior: checkpoint format and strictness, the value itself, goal capture and caches."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch

from priorzoo.envs import LAYOUTS, MetaWorldEnv
from priorzoo.errors import UsageError
from priorzoo.priors import build_prior, vip
from priorzoo.priors.policy import scripted_policy
from priorzoo.tasks import get_task

TASK = get_task("drawer-close")
# ResNet-50 at 224 px runs at 2-15 img/s on this CPU; the same net on 56 px crops keeps tests fast
SMALL = (64, 56)  # (resize, crop)


class Idle:
    """A stand-in expert that never moves, so drawer-close is never solved."""

    def get_action(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros(4)


@pytest.fixture(scope="module")
def official_state() -> dict[str, torch.Tensor]:
    """A randomly initialised VIP in the official layout: DataParallel keys `module.convnet.*`."""
    torch.manual_seed(0)
    return {f"module.{k}": v for k, v in vip.VIPEncoder().state_dict().items()}


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory, official_state):
    path = tmp_path_factory.mktemp("vip") / "model.pt"
    torch.save({"vip": official_state}, path)
    return path


@pytest.fixture(scope="module")
def prior(ckpt):
    p = build_prior(f"value=vip@{ckpt}", TASK, seed=0)
    p.encoder.resize, p.encoder.crop = SMALL
    return p


@pytest.fixture
def env(render_env):
    return render_env  # conftest's one rendering env of the process (drawer-close, seed 0, random layout)


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(vip.CACHE_ENV, str(tmp_path / "cache"))
    return tmp_path / "cache" / "goals"


def fresh(prior) -> vip.GoalImageValue:
    """A new prior instance (empty in-memory goals) sharing the loaded encoder."""
    return vip.GoalImageValue(TASK, 0, prior.encoder)


def some_frames(env, episode_seed: int, n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(episode_seed)
    frames = [env.reset(episode_seed).frame]
    frames += [env.step(rng.uniform(-1, 1, 4)).frame for _ in range(n - 1)]
    return frames


# ---- architecture and checkpoints -------------------------------------------------------------
def test_resnet50_has_torchvision_layout():
    net = vip.ResNet50(1024)
    sd = net.state_dict()
    # measured on torchvision 0.29.1: resnet50() with fc = Linear(2048, 1024)
    assert len(sd) == 320 and sum(p.numel() for p in net.parameters()) == 25_606_208
    assert sd["conv1.weight"].shape == (64, 3, 7, 7)
    assert sd["layer1.0.downsample.0.weight"].shape == (256, 64, 1, 1)
    assert sd["layer2.0.conv2.weight"].shape == (128, 128, 3, 3)  # stride on the 3x3 conv (v1.5)
    assert "layer3.5.bn3.num_batches_tracked" in sd and "layer1.1.downsample.0.weight" not in sd
    assert sd["fc.weight"].shape == (1024, 2048)


def test_resnet50_matches_torchvision():
    models = pytest.importorskip("torchvision.models")
    transforms = pytest.importorskip("torchvision.transforms")
    ref = models.resnet50()
    ref.fc = torch.nn.Linear(2048, 1024)
    a, b = ref.state_dict(), vip.ResNet50(1024).state_dict()
    assert list(a) == list(b) and all(a[k].shape == b[k].shape for k in a)
    official = torch.nn.Sequential(
        transforms.Resize(256), transforms.CenterCrop(224), transforms.Normalize(vip.IMAGENET_MEAN, vip.IMAGENET_STD)
    )
    frames = torch.randint(0, 256, (2, 3, 84, 84), dtype=torch.uint8)
    torch.testing.assert_close(vip.VIPEncoder().preprocess(frames), official(frames.float() / 255.0))


def test_official_checkpoint_loads(prior, official_state, ckpt):
    assert isinstance(prior, vip.VIPValue) and prior.needs == {"frame"}
    mine = prior.encoder.state_dict()
    for key in ["module.convnet.conv1.weight", "module.convnet.layer4.2.bn3.running_var", "module.convnet.fc.bias"]:
        assert torch.equal(mine[key.removeprefix("module.")], official_state[key])
    assert isinstance(vip.load_vip_checkpoint(ckpt.parent), vip.VIPEncoder)  # a folder holding model.pt


def _without(state, key):
    return {k: v for k, v in state.items() if k != key}


@pytest.mark.parametrize(
    "case, problem",
    [
        ("missing", "missing keys convnet.layer3.1.bn2.running_mean"),
        ("renamed", "missing keys convnet.fc.weight; unexpected keys convnet.fc.weights"),
        ("shape", "shape mismatch (checkpoint vs module) convnet.fc.bias (1000,) vs (1024,), convnet.fc.weight (1000, 2048) vs (1024, 2048)"),
        ("no-vip-key", "no 'vip' entry (found: state_dict)"),
        ("pickled", "pickled objects (argparse.Namespace) that only load with weights_only=False"),
        ("garbage", "is not a torch checkpoint"),
        ("truncated", "is not a readable torch file"),
    ],
)
def test_bad_checkpoints_are_refused(tmp_path, official_state, case, problem):
    path = tmp_path / f"{case}.pt"
    state = official_state
    if case == "garbage":
        path.write_bytes(b"certainly not a checkpoint")
    elif case == "truncated":
        torch.save({"vip": {"module.convnet.fc.bias": torch.zeros(1024)}}, path)
        path.write_bytes(path.read_bytes()[:-100])
    else:
        payload = {
            "missing": lambda: {"vip": _without(state, "module.convnet.layer3.1.bn2.running_mean")},
            "renamed": lambda: {"vip": {**_without(state, "module.convnet.fc.weight"),
                                        "module.convnet.fc.weights": state["module.convnet.fc.weight"]}},
            "shape": lambda: {"vip": {**state, "module.convnet.fc.weight": torch.zeros(1000, 2048),
                                      "module.convnet.fc.bias": torch.zeros(1000)}},
            "no-vip-key": lambda: {"state_dict": {}},
            "pickled": lambda: {"vip": {}, "args": argparse.Namespace(lr=1e-4)},
        }[case]()  # fmt: skip
        torch.save(payload, path)
    with pytest.raises(UsageError) as err:
        build_prior(f"value=vip@{path}", TASK, seed=0)
    message = str(err.value)
    assert str(path) in message and problem in message and "\n" not in message


# ---- the value --------------------------------------------------------------------------------
def test_goal_frame_has_value_zero_and_others_are_negative(prior, env, cache):
    prior.begin_episode(env, 1)
    goal = vip.read_goal(cache / f"{vip.goal_key(env, 1)}.png", env.image_size)
    assert goal is not None
    assert prior({"frame": goal[None]})[0] == 0.0  # same input, same computation as the goal's embedding
    values = prior({"frame": np.stack([goal] + some_frames(env, 1, 4))})
    assert values.shape == (5,) and values.dtype == np.float32
    assert abs(values[0]) < 1e-3 * np.abs(values[1:]).min()  # another batch size may round differently
    assert (values[1:] < 0).all()


def test_batched_equals_one_by_one(prior, env, monkeypatch):
    monkeypatch.setattr(vip, "CHUNK", 2)  # 5 frames: chunks of 2, 2, 1
    prior.begin_episode(env, 1)
    frames = np.stack(some_frames(env, 2, 5))
    one_by_one = np.concatenate([prior({"frame": f[None]}) for f in frames])
    np.testing.assert_allclose(prior({"frame": frames}), one_by_one, rtol=1e-4, atol=1e-4)


def test_bf16_is_close_to_fp32(prior, env):
    frames = np.stack(some_frames(env, 3, 3))
    fp32, bf16 = prior.embed(frames), vip.GoalImageValue(TASK, 0, prior.encoder, bf16=True).embed(frames)
    assert bf16.dtype == torch.float32
    assert ((bf16 - fp32).norm() / fp32.norm()).item() < 0.03


def test_values_need_a_goal_first(prior, env):
    with pytest.raises(RuntimeError, match="begin_episode"):
        fresh(prior)({"frame": env.reset(0).frame[None]})


def test_needs_a_rendering_env(prior):
    with pytest.raises(UsageError, match="needs images"):
        prior.begin_episode(MetaWorldEnv(TASK, 0), 0)


# ---- goal images ------------------------------------------------------------------------------
def test_goal_is_the_frame_where_the_expert_first_succeeds(env, tmp_path):
    goal, succeeded = vip.capture_goal(env, 2)
    assert succeeded
    expert, step = scripted_policy(TASK), env.reset(2)
    assert not np.array_equal(step.frame, goal)
    flags = []
    while not np.array_equal(step.frame, goal):
        assert not step.last, "the goal frame never appeared in the expert's rollout"
        flags.append(step.success)
        step = env.step(np.clip(expert.get_action(step.state.astype(np.float64)), -1, 1))
    assert step.success == 1.0 and not any(flags)  # the env reported success there, and not before
    vip.write_goal(tmp_path / "g.png", goal)
    np.testing.assert_array_equal(vip.read_goal(tmp_path / "g.png", env.image_size), goal)  # PNG is lossless


def test_goal_cache_is_reused(prior, env, cache, monkeypatch):
    first = fresh(prior)
    first.begin_episode(env, 3)
    file = cache / f"{vip.goal_key(env, 3)}.png"
    assert file.is_file()
    monkeypatch.setattr(vip, "capture_goal", lambda *args: pytest.fail("the goal was rolled out again"))
    second = fresh(prior)
    second.begin_episode(env, 3)  # from the disk cache
    assert torch.equal(second.goal, first.goal)
    file.unlink()
    second.begin_episode(env, 3)  # from memory
    assert torch.equal(second.goal, first.goal)


def test_expert_failure_gives_the_last_frame_warned_once_and_not_cached(prior, env, cache, monkeypatch, capsys):
    monkeypatch.setattr(vip, "scripted_policy", lambda task: Idle())
    frame, succeeded = vip.capture_goal(env, 4)
    step = env.reset(4)
    while not step.last:
        step = env.step(np.zeros(4))
    assert not succeeded and np.array_equal(frame, step.frame)
    p = fresh(prior)
    p.begin_episode(env, 4)
    p.begin_episode(env, 5)
    assert capsys.readouterr().err.count("warning: the scripted expert did not solve drawer-close") == 1
    assert not list(cache.rglob("*.png"))


def test_goal_keys_follow_the_layout():
    fixed, other_run, random = (MetaWorldEnv(TASK, 0, layout="fixed"), MetaWorldEnv(TASK, 1, layout="fixed"),
                                MetaWorldEnv(TASK, 0))  # fmt: skip
    assert vip.goal_key(fixed, 1) == vip.goal_key(fixed, 2) != vip.goal_key(other_run, 1)
    assert vip.goal_key(random, 1) != vip.goal_key(random, 2)
    # a random layout is drawn from the episode seed alone, so runs with other seeds share its goal
    assert vip.goal_key(random, 1) == vip.goal_key(MetaWorldEnv(TASK, 5), 1)
    np.testing.assert_array_equal(random.reset(1).state, MetaWorldEnv(TASK, 5).reset(1).state)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_goal_capture_leaves_the_episode_unchanged(layout):
    env, action = MetaWorldEnv(TASK, 3, layout=layout), np.full(4, 0.3)
    env.render = lambda: np.zeros((3, 84, 84), np.uint8)  # the states are under test, not the image
    before = [env.reset(11).state, env.step(action).state]
    vip.capture_goal(env, 11)
    after = [env.reset(11).state, env.step(action).state]
    np.testing.assert_array_equal(np.stack(before), np.stack(after))
