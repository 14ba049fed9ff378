"""Grouped seeds: G runs' networks side by side (priorzoo.agent.group), trained by one Trainer,
give each run what it gets alone, and store it exactly like a run alone."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest
import torch
from conftest import tiny_config

from priorzoo.agent import group
from priorzoo.agent.drqv2 import AgentConfig, DrQV2Agent
from priorzoo.agent.sac import SACAgent, SACConfig
from priorzoo.errors import UsageError
from priorzoo.trainer import train, train_group


def batch(members: int, n: int = 32, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {"obs": torch.randn(members, n, 39, generator=g), "action": torch.rand(members, n, 4, generator=g) * 2 - 1,
            "reward": torch.randn(members, n, 1, generator=g), "discount": torch.full((members, n, 1), 0.97),
            "next_obs": torch.randn(members, n, 39, generator=g),
            "prior_action": torch.rand(members, n, 4, generator=g) * 2 - 1,
            "succeeded": (torch.rand(members, n, 1, generator=g) > 0.5).float()}  # fmt: skip


def test_a_members_matmul_is_its_slice_of_the_batched_one():
    g = torch.Generator().manual_seed(0)
    x, w, b = torch.randn(3, 64, 40, generator=g), torch.randn(3, 40, 50, generator=g), torch.randn(3, 1, 50, generator=g)
    for dtype in (torch.float32, torch.bfloat16):
        full = torch.baddbmm(b.to(dtype), x.to(dtype), w.to(dtype))
        alone = torch.baddbmm(b[1:2].to(dtype), x[1:2].to(dtype), w[1:2].to(dtype))
        assert torch.equal(full[1:2], alone), dtype


def test_member_state_is_the_plain_torch_layout():
    """A member read out loads strictly into plain nn.Linear / nn.LayerNorm layers and computes
    the same function."""
    agent = DrQV2Agent(AgentConfig(obs="state", hidden_dim=32, feature_dim=16), (39,), 4, seeds=(3, 4))
    plain = torch.nn.Sequential()
    plain.trunk = torch.nn.Sequential(torch.nn.Linear(39, 16), torch.nn.LayerNorm(16), torch.nn.Tanh())
    plain.policy = torch.nn.Sequential(torch.nn.Linear(16, 32), torch.nn.ReLU(), torch.nn.Linear(32, 32),
                                       torch.nn.ReLU(), torch.nn.Linear(32, 4))  # fmt: skip
    plain.load_state_dict(agent.state_dict(1)["actor"], strict=True)
    obs = torch.randn(2, 5, 39)
    with torch.no_grad():
        expected = torch.tanh(plain.policy(plain.trunk(obs[1])))
        torch.testing.assert_close(agent.actor(obs)[1], expected, atol=1e-6, rtol=1e-5)
    # and back: a plain state of the wrong shape is refused
    wrong = {**agent.state_dict(0)["actor"], "trunk.0.weight": torch.zeros(16, 38)}
    with pytest.raises(RuntimeError, match="trunk.0.weight"):
        group.load_member_state(agent.actor, 0, wrong)


@pytest.mark.parametrize("bf16", [False, True], ids=["fp32", "bf16"])
def test_a_pixel_encoder_member_is_plain_convolutions_of_normalised_pixels(bf16):
    """Member i of the grouped encoder, read out, loads strictly into plain nn.Conv2d layers that
    compute it on obs / 255 - 0.5 (which the grouped encoder folds into its first layer's weights
    and reads from raw uint8 frames)."""
    agent = DrQV2Agent(AgentConfig(obs="pixels", hidden_dim=32, feature_dim=16, bf16=bf16), (9, 24, 24), 4,
                       seeds=(3, 4))  # fmt: skip
    plain = torch.nn.Sequential(torch.nn.Conv2d(9, 32, 3, stride=2), torch.nn.ReLU(),
                                *[m for _ in range(3) for m in (torch.nn.Conv2d(32, 32, 3), torch.nn.ReLU())])  # fmt: skip
    plain.load_state_dict({k.removeprefix("convnet."): v for k, v in agent.state_dict(1)["encoder"].items()},
                          strict=True)  # fmt: skip
    obs = torch.randint(0, 256, (2, 5, 9, 24, 24), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        expected = plain(obs[1].float() / 255.0 - 0.5).flatten(1)
        got = agent.encoder(obs)[1]
    assert got.dtype == torch.float32 and got.shape == expected.shape
    torch.testing.assert_close(got, expected, atol=3e-2 if bf16 else 1e-5, rtol=3e-2 if bf16 else 1e-5)


def drqv2(seeds, bf16=False):
    cfg = AgentConfig(obs="state", hidden_dim=64, feature_dim=16, success_bc=1.0, prior_gate=True, num_expl_steps=0,
                      bf16=bf16)  # fmt: skip
    return DrQV2Agent(cfg, (39,), 4, seeds)


def sac(seeds):
    return SACAgent(SACConfig(hidden_dim=64, num_expl_steps=0), (39,), 4, seeds)


@pytest.mark.parametrize("make", [drqv2, lambda seeds: drqv2(seeds, bf16=True), sac], ids=["drqv2", "drqv2-bf16", "sac"])
def test_a_grouped_member_trains_like_the_same_seed_alone(make):
    together, alone = make((3, 4)), make((4,))
    for name in ("actor", "critic"):  # the same initial weights: member 1 drew from seed 4 only
        for k, v in alone.state_dict(0)[name].items():
            assert torch.equal(v, together.state_dict(1)[name][k]), k
    obs = np.random.default_rng(0).normal(size=(2, 39)).astype(np.float32)
    prior = np.zeros((2, 4), np.float32)
    for step in range(6):
        b = batch(2, seed=step)
        m_together = together.update(b, step=10)
        m_alone = alone.update({k: v[1:] for k, v in b.items()}, step=10)
        for k, v in m_alone[0].items():
            assert m_together[1][k] == pytest.approx(v, rel=1e-4, abs=1e-5), k
        a_together, _ = together.act(obs, 10, eval_mode=False, prior_action=prior)
        a_alone, _ = alone.act(obs[1:], 10, eval_mode=False, prior_action=prior[1:])
        np.testing.assert_allclose(a_together[1], a_alone[0], atol=1e-4)
    for name in ("actor", "critic", "critic_target"):
        for k, v in alone.state_dict(0)[name].items():
            torch.testing.assert_close(together.state_dict(1)[name][k], v, atol=1e-4, rtol=1e-4)


def test_a_member_moves_between_groups_exactly():
    """Member 1 of one group, loaded as member 0 of another (optimiser and generator included),
    continues exactly as it would have."""
    cfg = AgentConfig(obs="state", hidden_dim=32, feature_dim=16)
    a, b = DrQV2Agent(cfg, (39,), 4, seeds=(1, 2)), DrQV2Agent(cfg, (39,), 4, seeds=(7, 8))
    for step in range(3):
        a.update(batch(2, seed=step), step)
    b.load_state_dict(a.state_dict(1), member=0)
    b.set_rng_state(a.rng_state(1), member=0)
    b.load_state_dict(a.state_dict(0), member=1)
    b.set_rng_state(a.rng_state(0), member=1)
    swapped = {k: v.flip(0) for k, v in batch(2, seed=9).items()}
    ma, mb = a.update(batch(2, seed=9), 5), b.update(swapped, 5)
    assert ma == mb[::-1]
    for k, v in a.state_dict(1)["critic_opt"]["state"].items():
        assert torch.equal(v["exp_avg"], b.state_dict(0)["critic_opt"]["state"][k]["exp_avg"])


def read_csv(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_grouped_runs_are_stored_like_runs_alone_and_resume(tmp_path):
    cfgs = [tiny_config(seed=s, frames=1000) for s in (1, 2)]
    alone = train(cfgs[1], tmp_path / "alone2", progress=False)
    grouped = train_group(cfgs, [tmp_path / "g1", tmp_path / "g2"], progress=False)
    # the same files, the same config, the same evaluation schedule
    names = lambda d: sorted(p.relative_to(d).as_posix() for p in d.rglob("*"))  # noqa: E731
    assert names(tmp_path / "g2") == names(tmp_path / "alone2")
    assert (tmp_path / "g2" / "config.json").read_text() == (tmp_path / "alone2" / "config.json").read_text()
    assert [r["frame"] for r in grouped[1]] == [r["frame"] for r in alone]
    # up to float rounding: the same episodes (state-only priors), returns within a small tolerance
    for ga, aa in zip(read_csv(tmp_path / "g2" / "train.csv"), read_csv(tmp_path / "alone2" / "train.csv")):
        assert ga["success"] == aa["success"] and float(ga["return"]) == pytest.approx(float(aa["return"]), rel=1e-3)
    # a grouped run's checkpoint resumes alone, and a group extends from its own checkpoints
    extended = train(tiny_config(seed=2, frames=1500), shutil.copytree(tmp_path / "g2", tmp_path / "g2x"),
                     progress=False)  # fmt: skip
    assert [r["frame"] for r in extended] == [0, 500, 1000, 1500] and extended[:3] == grouped[1]
    more = train_group([tiny_config(seed=s, frames=1500) for s in (1, 2)], [tmp_path / "g1", tmp_path / "g2"],
                       progress=False)  # fmt: skip
    straight = train_group([tiny_config(seed=s, frames=1500) for s in (1, 2)], [tmp_path / "s1", tmp_path / "s2"],
                           progress=False)  # fmt: skip
    timeless = lambda runs: [[{k: v for k, v in r.items() if k != "wall_time"} for r in rows] for rows in runs]  # noqa: E731
    assert timeless(more) == timeless(straight)  # the same group resumed == uninterrupted, exactly
    assert json.loads((tmp_path / "g1" / "config.json").read_text())["frames"] == 1500


def test_a_group_refuses_runs_that_differ_beyond_the_seed(tmp_path):
    with pytest.raises(UsageError, match="only in their seed"):
        train_group([tiny_config(seed=1), tiny_config(seed=2, batch_size=64)], [tmp_path / "a", tmp_path / "b"],
                    progress=False)  # fmt: skip
    train(tiny_config(seed=1, frames=500), tmp_path / "c", progress=False)
    with pytest.raises(UsageError, match="same point"):
        train_group([tiny_config(seed=1, frames=1000), tiny_config(seed=2, frames=1000)],
                    [tmp_path / "c", tmp_path / "d"], progress=False)  # fmt: skip


FRAMES_SCRIPT = """
import hashlib, sys
import numpy as np
from priorzoo.envs import MetaWorldEnv
from priorzoo.tasks import get_task
envs = [MetaWorldEnv(get_task("hammer"), seed=1, render=True)] if sys.argv[1] == "two" else []
envs.append(MetaWorldEnv(get_task("drawer-open"), seed=2, render=True))
frames = [[e.reset(5).frame] for e in envs]
rng = np.random.default_rng(0)
for _ in range(10):
    action = rng.uniform(-1, 1, 4).astype(np.float32)
    for e, f in zip(envs, frames):
        f.append(e.step(action).frame)
print(hashlib.md5(np.stack(frames[-1]).tobytes()).hexdigest())
"""


def test_a_groups_rendering_envs_draw_what_each_draws_alone():
    """A group's members render in one process, interleaved: an env's frames are those it renders
    in a process of its own."""
    import subprocess
    import sys

    from conftest import ROOT, subprocess_env

    def digest(mode: str) -> str:
        done = subprocess.run([sys.executable, "-c", FRAMES_SCRIPT, mode], cwd=ROOT, env=subprocess_env(),
                              capture_output=True, text=True, timeout=120)  # fmt: skip
        assert done.returncode == 0, done.stderr[-2000:]
        return done.stdout.split()[-1]

    assert digest("two") == digest("one")
