"""Replay of whole episodes, storing what the priors said at every observation.

Episode arrays have one row per observation k = 0..T (T agent steps): `state`, `frame` (when
rendered), `action[k]` (taken at obs k; the last row is padding), `env_reward[k]` and
`success[k]` (what arrived with obs k), and the prior outputs at obs k: `prior_action`,
`prior_value`, `prior_success`. Rewards are computed from these stored numbers when a batch is
sampled, so n-step targets never re-query a prior and a resumed run sees the same rewards.

Episodes never terminate in Meta-World (time limit only), so every n-step target bootstraps;
as in DrQ-v2, transitions whose n steps would cross the episode end are not sampled as starts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from priorzoo.errors import unknown
from priorzoo.files import atomic_write

REWARDS = ("priors", "dense")


@dataclass(frozen=True)
class RewardConfig:
    source: str = "priors"  # "priors": FAC's reward; "dense": Meta-World's shaped reward
    alpha: float = 100.0  # weight of the success prior
    shaping_gamma: float = 0.99  # gamma in gamma * V(s') - V(s)
    scale: float = 1.0  # every FAC reward times this: alpha's weight against the shaping is kept

    def __post_init__(self):  # a preset or config.json naming another source would train on FAC's silently
        if self.source not in REWARDS:
            raise unknown("reward source", self.source, REWARDS)


def fac_reward(success_next: np.ndarray, value: np.ndarray, value_next: np.ndarray,
               alpha: float, gamma: float) -> np.ndarray:
    """r_t = alpha * M_R(s_{t+1}) + gamma * M_V(s_{t+1}) - M_V(s_t).

    M_R is read at the observation the action led to: DrQ-v2's time step t carries the reward
    that arrived with observation t, the paper's s_t.
    """
    return alpha * success_next + gamma * value_next - value


def transition_rewards(ep: dict[str, np.ndarray], cfg: RewardConfig) -> np.ndarray:
    """Reward of each transition k -> k+1 of episodes shaped (..., T+1)."""
    if cfg.source == "dense":
        return ep["env_reward"][..., 1:]
    return cfg.scale * fac_reward(ep["prior_success"][..., 1:], ep["prior_value"][..., :-1],
                                  ep["prior_value"][..., 1:], cfg.alpha, cfg.shaping_gamma)  # fmt: skip


def stack_indices(k: np.ndarray, frame_stack: int) -> np.ndarray:
    """Frames k-n+1..k, repeating the first frame at the episode start (DrQ-v2's frame stack)."""
    return np.maximum(k[..., None] + np.arange(1 - frame_stack, 1), 0)


def stacked_frames(frames: np.ndarray, ep: np.ndarray, k: np.ndarray, frame_stack: int) -> np.ndarray:
    """Frames (E, T+1, 3, H, W) of episodes ep at positions k -> (..., 3*frame_stack, H, W).
    Indexes the stacked frames directly: taking whole episodes first copied a batch's episodes
    (87 MB at batch 64, 84 px) to keep 1.5% of them, a fifth of a small pixel update's time."""
    picked = frames[ep[..., None], stack_indices(k, frame_stack)]
    return picked.reshape(*picked.shape[:-4], -1, *picked.shape[-2:])


def stack_batches(batches: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Members' batches (B, ...) -> one (G, B, ...) batch, the agent's input (a view for G = 1)."""
    if len(batches) == 1:
        return {k: v.unsqueeze(0) for k, v in batches[0].items()}
    return {k: torch.stack([b[k] for b in batches]) for k in batches[0]}


class Replay:
    def __init__(self, fields: dict[str, tuple[tuple[int, ...], np.dtype]], steps_per_episode: int,
                 capacity: int, obs_key: str, frame_stack: int, nstep: int, discount: float,
                 reward: RewardConfig, seed: int) -> None:  # fmt: skip
        self.T = steps_per_episode
        assert self.T >= nstep, "episodes must be at least nstep long"
        self.capacity = max(1, capacity // self.T)  # in episodes
        self.fields = fields
        self.data = {k: np.zeros((self.capacity, self.T + 1, *shape), dtype) for k, (shape, dtype) in fields.items()}
        self.obs_key, self.frame_stack = obs_key, frame_stack
        self.nstep, self.discount, self.reward = nstep, discount, reward
        self.rng = np.random.default_rng([seed, 7])
        self.num_episodes = 0  # ever added

    def __len__(self) -> int:
        return min(self.num_episodes, self.capacity)

    def add(self, episode: dict[str, np.ndarray]) -> None:
        slot = self.num_episodes % self.capacity
        for key in self.fields:
            assert episode[key].shape[0] == self.T + 1, (key, episode[key].shape)
            self.data[key][slot] = episode[key]
        self.num_episodes += 1

    def obs_at(self, ep: np.ndarray, k: np.ndarray) -> np.ndarray:
        if self.obs_key == "frame":
            return stacked_frames(self.data["frame"], ep, k, self.frame_stack)
        return self.data[self.obs_key][ep, k]

    def sample(self, batch_size: int) -> dict[str, torch.Tensor]:
        ep = self.rng.integers(0, len(self), batch_size)
        k = self.rng.integers(0, self.T - self.nstep + 1, batch_size)
        window = k[:, None] + np.arange(self.nstep)
        steps = {key: self.data[key][ep[:, None], np.concatenate([window, window[:, -1:] + 1], 1)]
                 for key in ("env_reward", "prior_success", "prior_value")}  # fmt: skip
        rewards = transition_rewards(steps, self.reward)  # (B, nstep)
        ret = (rewards * self.discount ** np.arange(self.nstep)).sum(1)
        batch = {
            "obs": self.obs_at(ep, k),
            "action": self.data["action"][ep, k],
            "reward": ret[:, None].astype(np.float32),
            "discount": np.full((batch_size, 1), self.discount**self.nstep, np.float32),
            "next_obs": self.obs_at(ep, k + self.nstep),
            "prior_action": self.data["prior_action"][ep, k],
            # the success prior fired somewhere in the episode (the `success_bc` extension's mask)
            "succeeded": (self.data["prior_success"][ep].max(1) > 0).astype(np.float32)[:, None],
        }
        return {key: torch.from_numpy(np.ascontiguousarray(v)) for key, v in batch.items()}

    # Episodes live on disk, one file each, written once; a checkpoint records how many count.
    @staticmethod
    def episode_path(folder: Path, index: int) -> Path:
        return folder / f"{index:07d}.npz"

    def save_episode(self, folder: Path, index: int, episode: dict[str, np.ndarray]) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        path = self.episode_path(folder, index)
        atomic_write(path, lambda tmp: np.savez(tmp, **{k: episode[k] for k in self.fields}))

    def load_episodes(self, folder: Path, count: int) -> None:
        """Refill from the first `count` saved episodes (the newest `capacity` of them)."""
        self.num_episodes = max(0, count - self.capacity)
        for index in range(self.num_episodes, count):
            with np.load(self.episode_path(folder, index)) as f:
                self.add({k: f[k] for k in self.fields})
