"""Replay: FAC's reward, n-step returns against hand computation, frame stacking, eviction, disk."""

from __future__ import annotations

import numpy as np
import pytest

from priorzoo.errors import UsageError
from priorzoo.replay import Replay, RewardConfig, fac_reward, stack_indices, stacked_frames, transition_rewards

T = 6  # agent steps per synthetic episode (T + 1 observations)
NSTEP, DISCOUNT = 3, 0.9
FIELDS = {"state": ((3,), np.float32), "action": ((4,), np.float32), "env_reward": ((), np.float32),
          "success": ((), np.float32), "prior_action": ((4,), np.float32),
          "prior_value": ((), np.float32), "prior_success": ((), np.float32)}


def episode(i: int) -> dict[str, np.ndarray]:
    """Episode i with known numbers: state[k] = (i, k, 0); rewards/values distinct per (i, k)."""
    k = np.arange(T + 1, dtype=np.float32)
    return {
        "state": np.stack([np.full(T + 1, i, np.float32), k, np.zeros(T + 1, np.float32)], 1),
        "action": np.stack([k + 10 * i, -k, k * 0 + i, k / 10], 1).astype(np.float32),
        "env_reward": (k * 1.5 + i).astype(np.float32),
        "success": (k >= 4).astype(np.float32),
        "prior_action": np.stack([k, k + 1, k + 2, k + 3 + i], 1).astype(np.float32) / 10,
        "prior_value": (np.sin(k + i) * 3).astype(np.float32),
        "prior_success": ((k + i) % 3 == 0).astype(np.float32),
    }


def make_replay(reward=RewardConfig("priors", alpha=100.0, shaping_gamma=0.99), capacity=1000, fields=FIELDS,
                obs_key="state", frame_stack=3, seed=0) -> Replay:
    return Replay(fields, T, capacity, obs_key, frame_stack, NSTEP, DISCOUNT, reward, seed)


def test_fac_reward_formula():
    succ = np.array([0.0, 1.0, 1.0])
    v = np.array([2.0, 0.5, -1.0])
    v_next = np.array([3.0, 0.0, 4.0])
    got = fac_reward(succ, v, v_next, alpha=100.0, gamma=0.99)
    np.testing.assert_allclose(got, [0.99 * 3 - 2, 100 + 0 - 0.5, 100 + 0.99 * 4 + 1])


def test_transition_rewards_priors_and_dense():
    ep = episode(2)
    cfg = RewardConfig("priors", alpha=7.0, shaping_gamma=0.5)
    r = transition_rewards(ep, cfg)
    assert r.shape == (T,)
    for k in range(T):
        want = 7.0 * ep["prior_success"][k + 1] + 0.5 * ep["prior_value"][k + 1] - ep["prior_value"][k]
        assert r[k] == pytest.approx(want, rel=1e-6)
    # the env's own reward and success never enter the priors' reward
    ep2 = {**ep, "env_reward": ep["env_reward"] * 0 + 999, "success": ep["success"] * 0 + 1}
    np.testing.assert_array_equal(transition_rewards(ep2, cfg), r)
    with pytest.raises(UsageError) as bad:  # a preset's typo is refused, not trained on as FAC's reward
        RewardConfig("dnse")
    assert str(bad.value) == "unknown reward source 'dnse' (did you mean 'dense'?); accepted: dense, priors"
    dense = transition_rewards(ep, RewardConfig("dense"))
    np.testing.assert_array_equal(dense, ep["env_reward"][1:])
    # batched (..., T+1)
    batch = {k: np.stack([episode(0)[k], episode(1)[k]]) for k in FIELDS}
    rb = transition_rewards(batch, cfg)
    assert rb.shape == (2, T)
    np.testing.assert_allclose(rb[1], transition_rewards(episode(1), cfg))


def decode(batch):
    """(episode id, step k) of each sampled obs, from the synthetic state."""
    obs = batch["obs"].numpy()
    return obs[:, 0].astype(int), obs[:, 1].astype(int)


@pytest.mark.parametrize("reward", [RewardConfig("priors", alpha=100.0, shaping_gamma=0.99),
                                    RewardConfig("priors", alpha=1.0, shaping_gamma=0.9),
                                    RewardConfig("dense")])
def test_nstep_return_by_hand(reward):
    replay = make_replay(reward)
    eps = [episode(i) for i in range(3)]
    for e in eps:
        replay.add(e)
    batch = replay.sample(500)
    assert batch["obs"].shape == (500, 3) and batch["reward"].shape == (500, 1)
    assert batch["discount"].shape == (500, 1) and batch["action"].shape == (500, 4)
    epi, k = decode(batch)
    assert set(k) == set(range(T - NSTEP + 1)), "every start 0..T-nstep, none crossing the end"
    assert set(epi) == {0, 1, 2}
    for b in range(500):
        e = eps[epi[b]]
        # hand computation of sum_{j<n} d^j r_{k+j}, where r_j is the reward of transition j -> j+1
        ret = 0.0
        for j in range(NSTEP):
            t = k[b] + j
            if reward.source == "dense":
                r = float(e["env_reward"][t + 1])
            else:
                r = (reward.alpha * float(e["prior_success"][t + 1])
                     + reward.shaping_gamma * float(e["prior_value"][t + 1]) - float(e["prior_value"][t]))
            ret += DISCOUNT**j * r
        assert batch["reward"][b, 0].item() == pytest.approx(ret, rel=1e-5, abs=1e-4)
        assert batch["discount"][b, 0].item() == pytest.approx(DISCOUNT**NSTEP)
        np.testing.assert_array_equal(batch["next_obs"][b].numpy(), e["state"][k[b] + NSTEP])
        np.testing.assert_array_equal(batch["action"][b].numpy(), e["action"][k[b]])
        np.testing.assert_array_equal(batch["prior_action"][b].numpy(), e["prior_action"][k[b]])
    assert batch["reward"].dtype == batch["obs"].dtype == batch["discount"].dtype


def test_sample_is_seeded():
    a, b, c = make_replay(seed=1), make_replay(seed=1), make_replay(seed=2)
    for r in (a, b, c):
        for i in range(3):
            r.add(episode(i))
    sa, sb, sc = a.sample(64), b.sample(64), c.sample(64)
    for key in sa:
        np.testing.assert_array_equal(sa[key].numpy(), sb[key].numpy())
    assert not np.array_equal(sa["obs"].numpy(), sc["obs"].numpy())


def test_stack_indices_and_frames():
    np.testing.assert_array_equal(stack_indices(np.array([0, 1, 2, 5]), 3),
                                  [[0, 0, 0], [0, 0, 1], [0, 1, 2], [3, 4, 5]])
    frames = np.zeros((T + 1, 3, 2, 2), np.uint8)
    for i in range(T + 1):
        frames[i] = i * 10 + np.arange(3)[:, None, None]  # channel c of frame i holds 10 i + c
    want = {0: [0, 0, 0], 1: [0, 0, 1], 4: [2, 3, 4], T: [T - 2, T - 1, T]}
    for k, idx in want.items():  # one episode, one position
        out = stacked_frames(frames[None], np.array(0), np.array(k), 3)
        assert out.shape == (9, 2, 2) and out.dtype == np.uint8
        np.testing.assert_array_equal(out, np.concatenate([frames[j] for j in idx]))
    # batched: frames (E, T+1, 3, H, W), one (episode, k) per sample, an episode drawn twice
    two = np.stack([frames, frames + 100])
    out = stacked_frames(two, np.array([1, 0, 1]), np.array([0, 2, 3]), 2)
    assert out.shape == (3, 6, 2, 2)
    np.testing.assert_array_equal(out[0], np.concatenate([frames[0], frames[0]]) + 100)
    np.testing.assert_array_equal(out[1], np.concatenate([frames[1], frames[2]]))
    np.testing.assert_array_equal(out[2], np.concatenate([frames[2], frames[3]]) + 100)


def test_replay_pixels_stacks_like_the_trainer_acts():
    """The obs the agent acted on (Trainer.agent_obs) equals the obs replay samples for it."""
    from types import SimpleNamespace

    from priorzoo.trainer import Trainer

    fields = {**FIELDS, "frame": ((3, 2, 2), np.uint8)}
    replay = make_replay(fields=fields, obs_key="frame", frame_stack=3)
    eps = []
    for i in range(2):
        e = episode(i)
        e["frame"] = (np.arange(T + 1, dtype=np.uint8)[:, None, None, None] * 3 + 50 * i
                      + np.zeros((1, 3, 2, 2), np.uint8))
        replay.add(e)
        eps.append(e)
    fake = SimpleNamespace(cfg=SimpleNamespace(obs="pixels", frame_stack=3))
    batch = replay.sample(200)
    obs, nxt = batch["obs"].numpy(), batch["next_obs"].numpy()
    assert obs.shape == (200, 9, 2, 2)
    for b in range(200):
        i = int(obs[b, 0, 0, 0] >= 50)
        e = eps[i]
        # find k: the last stacked frame is frame k
        k = int((obs[b, 6, 0, 0] - 50 * i) // 3)
        acted = Trainer.agent_obs(fake, list(e["frame"][: k + 1]), None)
        np.testing.assert_array_equal(obs[b], acted)
        acted_next = Trainer.agent_obs(fake, list(e["frame"][: k + NSTEP + 1]), None)
        np.testing.assert_array_equal(nxt[b], acted_next)


def test_ring_buffer_evicts_oldest():
    replay = make_replay(capacity=3 * T)  # capacity counts transitions: 3 episodes
    assert replay.capacity == 3
    for i in range(5):
        replay.add(episode(i))
    assert len(replay) == 3 and replay.num_episodes == 5
    held = sorted(int(replay.data["state"][s, 0, 0]) for s in range(3))
    assert held == [2, 3, 4]
    epi, _ = decode(replay.sample(300))
    assert set(epi) == {2, 3, 4}
    # a capacity smaller than one episode still keeps one
    small = make_replay(capacity=2)
    small.add(episode(0))
    small.add(episode(1))
    assert len(small) == 1 and set(decode(small.sample(20))[0]) == {1}


def test_episode_length_checked():
    replay = make_replay()
    bad = {k: v[:-1] for k, v in episode(0).items()}
    with pytest.raises(AssertionError):
        replay.add(bad)


def test_save_load_round_trip(tmp_path):
    src = make_replay(capacity=3 * T, seed=4)
    folder = tmp_path / "replay"
    for i in range(5):
        e = episode(i)
        e["extra"] = np.zeros(T + 1)  # not a field: not saved
        src.save_episode(folder, i, e)
        src.add(e)
    files = sorted(p.name for p in folder.iterdir())
    assert files == [f"{i:07d}.npz" for i in range(5)]  # no temporary files left
    with np.load(folder / "0000003.npz") as f:
        assert set(f.files) == set(FIELDS)
        for k in FIELDS:
            np.testing.assert_array_equal(f[k], episode(3)[k])
            assert f[k].dtype == episode(3)[k].dtype
    dst = make_replay(capacity=3 * T, seed=4)
    dst.load_episodes(folder, 5)
    assert dst.num_episodes == 5 and len(dst) == 3
    for k in FIELDS:
        np.testing.assert_array_equal(dst.data[k], src.data[k])  # same slots, same contents
    # so the same RNG state samples the same batch (what resume relies on)
    sa, sb = src.sample(32), dst.sample(32)
    for key in sa:
        np.testing.assert_array_equal(sa[key].numpy(), sb[key].numpy())
    # the count decides which files count: episode 4 is ignored here
    part = make_replay(capacity=3 * T)
    part.load_episodes(folder, 4)
    assert part.num_episodes == 4
    assert sorted(int(part.data["state"][s, 0, 0]) for s in range(3)) == [1, 2, 3]
    none = make_replay()
    none.load_episodes(folder, 0)
    assert len(none) == 0
