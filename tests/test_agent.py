"""DrQ-v2 / FAC agent: the policy-prior term, state round trips, pixel updates, augmentation."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from priorzoo.agent.drqv2 import AgentConfig, DrQV2Agent, RandomShift, sample_action

PRIOR = torch.tensor([0.6, -0.6, 0.3, -0.9])


def state_agent(seed=0, **kw) -> DrQV2Agent:
    cfg = AgentConfig(obs="state", hidden_dim=32, feature_dim=16, device="cpu", **kw)
    return DrQV2Agent(cfg, (39,), 4, seeds=(seed,))


def state_batch(n=64, seed=0, prior=PRIOR) -> dict[str, torch.Tensor]:
    """One member's batch, (1, n, ...)."""
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(1, n, 39, generator=g),
        "action": torch.rand(1, n, 4, generator=g) * 2 - 1,
        "reward": torch.randn(1, n, 1, generator=g),
        "discount": torch.full((1, n, 1), 0.99**3),
        "next_obs": torch.randn(1, n, 39, generator=g),
        "prior_action": prior.expand(1, n, 4).clone(),
    }


def act(agent, obs, step, eval_mode, prior_action=None) -> tuple[np.ndarray, bool]:
    """A one-member agent's action for one observation, and whether it was the prior's."""
    actions, on_prior = agent.act(obs[None], step, eval_mode, None if prior_action is None else prior_action[None])
    return actions[0], bool(on_prior[0])


def mean_gap(agent, obs, prior=PRIOR) -> float:
    with torch.no_grad():
        return ((agent.actor(agent.encode(obs)) - prior) ** 2).sum(-1).mean().item()


def actor_params(agent):
    return [p.detach().clone() for p in agent.actor.parameters()]


def test_beta_pulls_actor_toward_prior():
    agent = state_agent(lr=1e-3, beta=1.0, std_init=0.1, std_final=0.1)
    batch = state_batch()
    before = mean_gap(agent, batch["obs"])
    for _ in range(150):
        m = agent.update_actor(batch["obs"], batch["prior_action"], step=0)
    after = mean_gap(agent, batch["obs"])
    assert after < 0.2 * before, (before, after)
    assert torch.isfinite(m["actor_loss"]).all() and (m["prior_gap"] >= 0).all()
    # and the same holds on observations it was not trained on
    fresh = state_batch(seed=1)["obs"]
    assert mean_gap(agent, fresh) < 0.5 * mean_gap(state_agent(), fresh)


def test_beta_zero_ignores_prior():
    a, b = state_agent(beta=0.0), state_agent(beta=0.0)
    batch = state_batch()
    ma = a.update_actor(batch["obs"], batch["prior_action"], step=0)  # same seed: same noise
    mb = b.update_actor(batch["obs"], -batch["prior_action"], step=0)
    for pa, pb in zip(a.actor.parameters(), b.actor.parameters()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)
    assert torch.equal(ma["actor_loss"], mb["actor_loss"])
    assert not torch.equal(ma["prior_gap"], mb["prior_gap"])  # still measured, just not optimized
    # control: with beta > 0 the prior does change the update
    c, d = state_agent(beta=1.0), state_agent(beta=1.0)
    c.update_actor(batch["obs"], batch["prior_action"], step=0)
    d.update_actor(batch["obs"], -batch["prior_action"], step=0)
    assert any(not torch.equal(pc, pd) for pc, pd in zip(c.actor.parameters(), d.actor.parameters()))


def test_beta_zero_full_update_ignores_prior():
    a, b = state_agent(beta=0.0), state_agent(beta=0.0)
    batch = state_batch()
    other = {**batch, "prior_action": torch.zeros_like(batch["prior_action"])}
    a.update(batch, step=100)
    b.update(other, step=100)
    for name in ("actor", "critic", "critic_target"):
        for pa, pb in zip(getattr(a, name).parameters(), getattr(b, name).parameters()):
            assert torch.equal(pa, pb), name


def test_update_moves_only_what_it_should():
    agent = state_agent()
    batch = state_batch()
    crit, targ, act = (copy.deepcopy(m.state_dict()) for m in (agent.critic, agent.critic_target, agent.actor))
    [m] = agent.update(batch, step=10)
    assert set(m) >= {"critic_loss", "q", "target_q", "actor_loss", "prior_gap"}
    assert all(np.isfinite(v) for v in m.values())
    for module, old in ((agent.critic, crit), (agent.actor, act), (agent.critic_target, targ)):
        new = module.state_dict()
        assert any(not torch.equal(new[k], old[k]) for k in old)
    # the target moved by tau = 0.01 of the way toward the (new) critic
    new_crit, new_targ = agent.critic.state_dict(), agent.critic_target.state_dict()
    for k in new_targ:
        if new_targ[k].dtype.is_floating_point:
            torch.testing.assert_close(new_targ[k], targ[k] + 0.01 * (new_crit[k] - targ[k]))


@pytest.mark.parametrize("bf16", [False, True], ids=["fp32", "bf16"])
def test_state_dict_round_trip(bf16):
    a = state_agent(seed=0, bf16=bf16)
    for i in range(3):
        a.update(state_batch(seed=i), step=i)
    b = state_agent(seed=1, bf16=bf16)
    obs = np.random.default_rng(0).normal(size=39).astype(np.float32)
    assert not np.array_equal(act(a, obs, 0, eval_mode=True)[0], act(b, obs, 0, eval_mode=True)[0])
    b.load_state_dict(copy.deepcopy(a.state_dict()))
    b.set_rng_state(a.rng_state())
    np.testing.assert_array_equal(act(a, obs, 0, eval_mode=True)[0], act(b, obs, 0, eval_mode=True)[0])
    for step in (0, 5000):  # exploration (uniform) and scheduled noise: same generator state -> same action
        np.testing.assert_array_equal(act(a, obs, step, eval_mode=False)[0], act(b, obs, step, eval_mode=False)[0])
    # optimizer state came along: the next update is identical too
    ma = a.update(state_batch(seed=7), step=3)
    mb = b.update(state_batch(seed=7), step=3)
    assert ma == mb
    for pa, pb in zip(a.critic.parameters(), b.critic.parameters()):
        assert torch.equal(pa, pb)


def test_state_dict_mismatch_raises():
    a = state_agent()
    state = a.state_dict()
    del state["critic_opt"]
    with pytest.raises(ValueError, match="critic_opt"):
        a.load_state_dict(state)


def test_act_ranges_and_schedule():
    agent = state_agent(num_expl_steps=100, std_init=1.0, std_final=0.1, std_steps=1000)
    obs = np.zeros(39, np.float32)
    assert agent.std(0) == pytest.approx(1.0) and agent.std(500) == pytest.approx(0.55)
    assert agent.std(1000) == pytest.approx(0.1) and agent.std(10**6) == pytest.approx(0.1)
    explore = np.stack([act(agent, obs, 0, eval_mode=False)[0] for _ in range(300)])
    assert explore.shape == (300, 4) and np.all(np.abs(explore) <= 1)
    assert abs(explore.mean()) < 0.1 and explore.std() > 0.5  # uniform on [-1, 1]
    mu = act(agent, obs, 0, eval_mode=True)[0]
    np.testing.assert_array_equal(mu, act(agent, obs, 0, eval_mode=True)[0])
    noisy = np.stack([act(agent, obs, 10**6, eval_mode=False)[0] for _ in range(300)])
    assert np.all(np.abs(noisy) < 1)
    assert abs(noisy.std(0).mean() - 0.1) < 0.03
    np.testing.assert_allclose(noisy.mean(0), mu, atol=0.03)


def test_sample_action_clip_and_range():
    g = torch.Generator().manual_seed(0)
    mu = torch.zeros(5000, 4, requires_grad=True)
    a = sample_action(mu, std=1.0, clip=0.3, noise=torch.randn(5000, 4, generator=g))
    assert a.abs().max() <= 0.3 + 1e-6
    a.sum().backward()
    assert torch.equal(mu.grad, torch.ones_like(mu))  # straight through
    b = sample_action(torch.full((100, 4), 0.99), std=1.0, clip=None, noise=torch.randn(100, 4, generator=g))
    assert b.max() < 1 and b.min() > -1


@pytest.mark.parametrize("bf16", [False, True])
def test_pixel_agent_update(bf16):
    size = 36
    cfg = AgentConfig(obs="pixels", hidden_dim=32, feature_dim=16, device="cpu", bf16=bf16)
    agent = DrQV2Agent(cfg, (9, size, size), 4)
    assert agent.encoder.repr_dim == 32 * ((size - 3) // 2 + 1 - 6) ** 2
    n = 8
    g = torch.Generator().manual_seed(0)
    batch = {
        "obs": torch.randint(0, 256, (1, n, 9, size, size), dtype=torch.uint8, generator=g),
        "next_obs": torch.randint(0, 256, (1, n, 9, size, size), dtype=torch.uint8, generator=g),
        "action": torch.rand(1, n, 4, generator=g) * 2 - 1,
        "reward": torch.randn(1, n, 1, generator=g),
        "discount": torch.full((1, n, 1), 0.97),
        "prior_action": torch.zeros(1, n, 4),
    }
    enc = copy.deepcopy(agent.encoder.state_dict())
    [m] = agent.update(batch, step=0)
    assert all(np.isfinite(v) for v in m.values()), m
    assert any(not torch.equal(agent.encoder.state_dict()[k], enc[k]) for k in enc), "encoder learns via critic"
    assert "encoder_opt" in agent.state_dict()
    a, _ = act(agent, batch["obs"][0, 0].numpy(), 0, eval_mode=True)
    assert a.shape == (4,) and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1)
    v = agent.value(batch["obs"][0])
    assert v.shape == (n,) and torch.isfinite(v).all()


def test_random_shift_is_the_padded_crop():
    """Image i is the replicate-padded image cropped at (x, y) = shift[i], exactly, in any dtype
    (the agent shifts raw uint8 frames); as DrQ-v2 computes it (pad, then bilinear resampling
    at integer offsets) up to that resampling's float error."""
    g = torch.Generator().manual_seed(0)
    pad, n, h = 4, 6, 20
    x = torch.randint(0, 256, (n, 9, h, h), generator=g, dtype=torch.uint8)
    shift = torch.randint(0, 2 * pad + 1, (n, 2), generator=g)
    out = RandomShift(pad)(x, shift)
    assert out.shape == x.shape and out.dtype == torch.uint8
    padded = torch.nn.functional.pad(x.float(), (pad,) * 4, mode="replicate")
    for i, (sx, sy) in enumerate(shift.tolist()):
        torch.testing.assert_close(out[i].float(), padded[i, :, sy:sy + h, sx:sx + h], atol=0, rtol=0)
    assert len({tuple(s) for s in shift.tolist()}) > 1  # shifts are per image
    eps = 1.0 / (h + 2 * pad)  # DrQ-v2's grid: pixel centres of the padded image, moved by the shift
    line = torch.linspace(-1.0 + eps, 1.0 - eps, h + 2 * pad)[:h]
    grid = torch.stack(torch.meshgrid(line, line, indexing="xy"), -1).expand(n, h, h, 2)
    grid = grid + shift.float().view(n, 1, 1, 2) * (2.0 / (h + 2 * pad))
    drqv2 = torch.nn.functional.grid_sample(padded, grid, padding_mode="zeros", align_corners=False)
    torch.testing.assert_close(out.float(), drqv2, atol=1e-3, rtol=0)
    torch.testing.assert_close(RandomShift(0)(x, torch.zeros(n, 2, dtype=torch.long)), x)  # pad 0: identity


# ---- FAC's extensions (off in the paper's preset) ------------------------------------------------
def test_q_norm_bounds_the_q_gradient_whatever_the_reward_scale():
    """With q_norm the actor's update is the same whether Q is ~1 or ~10^4 (rewards x 10^4)."""
    grads = {}
    for q_norm in (0.0, 2.5):
        for scale in (1.0, 1e4):
            agent = state_agent(q_norm=q_norm, beta=1.0)
            with torch.no_grad():  # the critic's output scaled, as a large alpha would make it
                for q in (agent.critic.q1, agent.critic.q2):
                    q[-1].weight.mul_(scale)
                    q[-1].bias.add_(scale)
            batch = state_batch()
            agent.update_actor(batch["obs"], batch["prior_action"], step=0)
            grads[q_norm, scale] = [p.detach().clone() for p in agent.actor.parameters()]
    changed = lambda a, b: max((x - y).abs().max().item() for x, y in zip(a, b))  # noqa: E731
    assert changed(grads[0.0, 1.0], grads[0.0, 1e4]) > 1e-4  # unnormalised: Q's scale matters
    assert changed(grads[2.5, 1.0], grads[2.5, 1e4]) < 1e-5  # normalised: it does not


def test_success_bc_imitates_successful_episodes_only():
    target = torch.tensor([0.8, -0.8, 0.5, 0.2])
    batch = state_batch()
    taken = target.expand(1, 64, 4).clone()
    taken[:, 32:] = -target  # the unsuccessful half did the opposite
    succeeded = torch.cat([torch.ones(1, 32, 1), torch.zeros(1, 32, 1)], dim=1)
    agent = state_agent(lr=1e-3, beta=0.0, success_bc=10.0, std_init=0.05, std_final=0.05)
    start = mean_gap(agent, batch["obs"][:, :32], target)
    for _ in range(150):
        agent.update_actor(batch["obs"], batch["prior_action"], 0, taken, succeeded)
    assert mean_gap(agent, batch["obs"][:, :32], target) < 0.2 * start
    off = state_agent(lr=1e-3, beta=0.0, success_bc=0.0, std_init=0.05, std_final=0.05)
    for _ in range(150):
        off.update_actor(batch["obs"], batch["prior_action"], 0, taken, succeeded)
    assert mean_gap(off, batch["obs"][:, :32], target) > 0.5 * start  # off: no pull at all


def test_prior_warmup_and_gate_act_on_the_prior():
    obs, prior = np.zeros(39, np.float32), PRIOR.numpy()
    agent = state_agent(num_expl_steps=100, prior_warmup=True)
    assert agent.acts_on_prior and not state_agent().acts_on_prior
    action, on_prior = act(agent, obs, 0, eval_mode=False, prior_action=prior)
    np.testing.assert_array_equal(action, prior)
    assert on_prior
    assert not np.array_equal(act(agent, obs, 100, eval_mode=False, prior_action=prior)[0], prior)  # warm-up over
    uniform = state_agent(num_expl_steps=100)  # without the switch: uniform noise as in DrQ-v2
    assert not np.array_equal(act(uniform, obs, 0, eval_mode=False, prior_action=prior)[0], prior)
    # the gate: the prior's action wherever the critic rates it higher than the actor's
    gated = state_agent(num_expl_steps=0, prior_gate=True)
    h = torch.as_tensor(obs)[None, None]
    acts = [act(gated, obs, 10**6, eval_mode=False, prior_action=prior) for _ in range(50)]
    for a, on_prior in acts:
        with torch.no_grad():
            q_prior = torch.min(*gated.critic(h, PRIOR[None, None])).item()
            q_a = torch.min(*gated.critic(h, torch.as_tensor(a)[None, None])).item()
        assert on_prior == np.array_equal(a, prior)
        assert on_prior or q_a >= q_prior
    corner = np.sign(prior)  # Q(s, a) = corner . a below: highest at a = corner, above any sample
    with torch.no_grad():  # make the critic prefer the prior's action: it is always taken
        for q in (gated.critic.q1, gated.critic.q2):  # weights are (member, in, out)
            for layer in (q[0], q[2], q[-1]):
                layer.weight.zero_()
                layer.bias.zero_()
            q[0].weight[0, -4:, 0] = torch.as_tensor(corner)
            q[2].weight[0, 0, 0] = 1.0
            q[-1].weight[0, 0, 0] = 1.0
    for _ in range(20):
        np.testing.assert_array_equal(act(gated, obs, 10**6, eval_mode=False, prior_action=corner)[0], corner)
    np.testing.assert_array_equal(act(gated, obs, 10**6, eval_mode=True, prior_action=corner)[0],
                                  act(gated, obs, 10**6, eval_mode=True)[0])  # evaluation never uses it
