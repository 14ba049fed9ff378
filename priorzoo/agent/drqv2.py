"""DrQ-v2 (Yarats et al., 2021) with Foundation Actor-Critic's policy term, in one file.

Read top to bottom: the pixel encoder and random-shift augmentation, actor and twin critic,
then `DrQV2Agent.update`. FAC changes DrQ-v2 in two places only:
  - the actor loss adds `beta * ||a - M_pi(s)||^2` (marked "FAC" below);
  - the reward is computed from the priors in the replay buffer (priorzoo.replay).
With beta = 0 and an environment reward this is plain DrQ-v2.

`obs="pixels"` is DrQ-v2 exactly (FACTS.md); `obs="state"` swaps the conv encoder for the
identity on Meta-World's 39-dim state and uses smaller MLPs sized for a CPU.

Four switches extend FAC, all off in the paper's method (marked "extension" below; measured in
reports/fac_cpu/): `q_norm` divides the actor's Q term by its batch magnitude (TD3+BC), so a
large alpha cannot swamp the prior term; and three uses of the policy prior from the paper's
follow-up (RLFP, CoRL 2024): `prior_warmup` acts with the prior instead of uniform noise in the
first `num_expl_steps`, `prior_gate` acts with the prior's action wherever the critic rates it
above the actor's, `success_bc` imitates the actions of episodes the success prior saw succeed.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from priorzoo.agent.base import register_agent


@dataclass
class AgentConfig:
    obs: str = "pixels"
    lr: float = 1e-4
    feature_dim: int = 50
    hidden_dim: int = 1024
    critic_target_tau: float = 0.01
    std_init: float = 1.0  # exploration std: linear(std_init, std_final, std_steps) in agent steps
    std_final: float = 0.1
    std_steps: int = 100_000
    stddev_clip: float = 0.3
    num_expl_steps: int = 2000  # uniform random actions before this agent step
    beta: float = 1.0  # FAC: weight of ||a - M_pi(s)||^2 in the actor loss; 0 = no policy prior
    q_norm: float = 0.0  # extension: > 0 scales the actor's -Q by q_norm / mean|Q| (0: off)
    prior_warmup: bool = False  # extension: the first num_expl_steps act with M_pi(s), not uniformly
    prior_gate: bool = False  # extension: act with M_pi(s) where min_k Q(s, M_pi(s)) > min_k Q(s, a)
    success_bc: float = 0.0  # extension: weight of ||a - a_taken||^2 on successful episodes' transitions
    bf16: bool = False  # bf16 autocast (+ channels_last for the encoder): 2-3x on CPUs with AMX
    device: str = "auto"


def resolve_device(name: str) -> torch.device:
    return torch.device(("cuda" if torch.cuda.is_available() else "cpu") if name == "auto" else name)


def orthogonal_init(m: nn.Module) -> None:
    if isinstance(m, nn.Linear):
        nn.init.orthogonal_(m.weight.data)
        m.bias.data.fill_(0.0)
    elif isinstance(m, nn.Conv2d):
        nn.init.orthogonal_(m.weight.data, nn.init.calculate_gain("relu"))
        m.bias.data.fill_(0.0)


class RandomShift(nn.Module):
    """Pad by `pad` pixels (replicate) and crop back at a random offset, per image (DrQ)."""

    def __init__(self, pad: int = 4) -> None:
        super().__init__()
        self.pad = pad

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, _, h, w = x.shape
        assert h == w
        x = F.pad(x, (self.pad,) * 4, mode="replicate")
        eps = 1.0 / (h + 2 * self.pad)
        arange = torch.linspace(-1.0 + eps, 1.0 - eps, h + 2 * self.pad, device=x.device)[:h]
        arange = arange.unsqueeze(0).repeat(h, 1).unsqueeze(2)
        base_grid = torch.cat([arange, arange.transpose(1, 0)], dim=2)
        base_grid = base_grid.unsqueeze(0).repeat(n, 1, 1, 1)
        shift = torch.randint(0, 2 * self.pad + 1, (n, 1, 1, 2), device=x.device, dtype=x.dtype)
        grid = base_grid + shift * (2.0 / (h + 2 * self.pad))
        return F.grid_sample(x, grid, padding_mode="zeros", align_corners=False)


class Encoder(nn.Module):
    """4 conv 3x3 layers (32 channels, first stride 2) on obs/255 - 0.5 -> 32*35*35 at 84 px."""

    def __init__(self, in_channels: int, image_size: int = 84) -> None:
        super().__init__()
        self.convnet = nn.Sequential(
            nn.Conv2d(in_channels, 32, 3, stride=2), nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=1), nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=1), nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=1), nn.ReLU(),
        )  # fmt: skip
        side = (image_size - 3) // 2 + 1 - 6
        self.repr_dim = 32 * side * side
        self.apply(orthogonal_init)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.convnet(obs / 255.0 - 0.5).flatten(1)


def mlp(inp: int, hidden: int, out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(inp, hidden), nn.ReLU(inplace=True),
        nn.Linear(hidden, hidden), nn.ReLU(inplace=True),
        nn.Linear(hidden, out),
    )  # fmt: skip


def trunk(repr_dim: int, feature_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(repr_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())


class Actor(nn.Module):
    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.trunk = trunk(repr_dim, feature_dim)
        self.policy = mlp(feature_dim, hidden_dim, action_dim)
        self.apply(orthogonal_init)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.policy(self.trunk(h)))  # the mean action


class Critic(nn.Module):
    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.trunk = trunk(repr_dim, feature_dim)
        self.q1 = mlp(feature_dim + action_dim, hidden_dim, 1)
        self.q2 = mlp(feature_dim + action_dim, hidden_dim, 1)
        self.apply(orthogonal_init)

    def forward(self, h: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([self.trunk(h), action], dim=-1)
        return self.q1(x), self.q2(x)


def adam(params, lr: float) -> torch.optim.Adam:
    # The fused kernel updates every tensor in one call: ~2.5x faster steps for small nets on CPU.
    return torch.optim.Adam(params, lr=lr, fused=True)


@contextlib.contextmanager
def frozen(module: nn.Module):
    """No weight gradients for `module` (gradients still flow through it to its inputs)."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


def sample_action(mu: torch.Tensor, std: float, clip: float | None) -> torch.Tensor:
    """mu + clip(N(0, std^2), -clip, clip), kept inside (-1, 1) with a straight-through clamp."""
    eps = torch.randn_like(mu) * std
    if clip is not None:
        eps = eps.clamp(-clip, clip)
    x = mu + eps
    clamped = x.clamp(-1.0 + 1e-6, 1.0 - 1e-6)
    return x - x.detach() + clamped.detach()


# `--set` keys of this agent -> (low, high, low excluded)
SETTABLE = {
    "q_norm": (0, None, False), "prior_warmup": (0, 1, False), "prior_gate": (0, 1, False),
    "success_bc": (0, None, False), "lr": (0, None, True), "feature_dim": (1, None, False),
    "hidden_dim": (1, None, False), "critic_target_tau": (0, 1, True), "std_init": (0, None, False),
    "std_final": (0, None, False), "std_steps": (1, None, False), "stddev_clip": (0, None, False),
    "num_expl_steps": (0, None, False),
}  # fmt: skip


# With the state: MLPs sized for a CPU, the exploration schedule of the state prototype.
@register_agent("drqv2", config=AgentConfig, state={"hidden_dim": 256, "std_steps": 50_000}, settable=SETTABLE)
class DrQV2Agent:
    def __init__(self, cfg: AgentConfig, obs_shape: tuple[int, ...], action_dim: int = 4) -> None:
        self.cfg, self.action_dim = cfg, action_dim
        self.device = resolve_device(cfg.device)
        pixels = cfg.obs == "pixels"
        self.encoder = (Encoder(obs_shape[0], obs_shape[-1]) if pixels else nn.Identity()).to(self.device)
        repr_dim = self.encoder.repr_dim if pixels else obs_shape[0]
        args = (repr_dim, action_dim, cfg.feature_dim, cfg.hidden_dim)
        self.actor = Actor(*args).to(self.device)
        self.critic = Critic(*args).to(self.device)
        self.critic_target = Critic(*args).to(self.device)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.aug = RandomShift(4) if pixels else nn.Identity()
        if pixels and cfg.bf16:
            self.encoder = self.encoder.to(memory_format=torch.channels_last)
        self.encoder_opt = adam(self.encoder.parameters(), cfg.lr) if pixels else None
        self.actor_opt = adam(self.actor.parameters(), cfg.lr)
        self.critic_opt = adam(self.critic.parameters(), cfg.lr)
        self.acted_on_prior = False  # whether the last `act` returned the prior's action

    def std(self, step: int) -> float:
        mix = min(max(step / self.cfg.std_steps, 0.0), 1.0)
        return (1.0 - mix) * self.cfg.std_init + mix * self.cfg.std_final

    def autocast(self):
        if not self.cfg.bf16:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=torch.bfloat16)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        if self.cfg.obs == "pixels":
            obs = obs.float()
            if self.cfg.bf16:
                obs = obs.contiguous(memory_format=torch.channels_last)
        with self.autocast():
            return self.encoder(obs).float()

    @property
    def acts_on_prior(self) -> bool:
        """Whether training-time `act` reads the policy prior's action (then pass `prior_action`)."""
        return self.cfg.prior_warmup or self.cfg.prior_gate

    @torch.no_grad()
    def act(self, obs, step: int, eval_mode: bool, prior_action=None):
        """One action for one observation (a numpy array), as numpy. `prior_action`: M_pi(obs),
        read by the extensions `prior_warmup` and `prior_gate` (None: no policy prior)."""
        h = self.encode(torch.as_tensor(obs, device=self.device).unsqueeze(0))
        mu = self.actor(h)
        prior = None if prior_action is None else torch.as_tensor(prior_action, device=self.device).view_as(mu)
        self.acted_on_prior = False
        if eval_mode:
            action = mu
        elif step < self.cfg.num_expl_steps:
            if self.cfg.prior_warmup and prior is not None:  # extension: warm up on the prior
                action, self.acted_on_prior = prior, True
            else:
                action = torch.empty_like(mu).uniform_(-1.0, 1.0)
        else:
            action = sample_action(mu, self.std(step), clip=None)
            if self.cfg.prior_gate and prior is not None:  # extension: the critic picks the better
                if torch.min(*self.critic(h, prior)) > torch.min(*self.critic(h, action)):
                    action, self.acted_on_prior = prior, True
        return action[0].cpu().numpy()

    @torch.no_grad()
    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """min_k Q_k(s, pi(s)): the oracle value prior reads a trained agent through this."""
        h = self.encode(obs.to(self.device))
        return torch.min(*self.critic(h, self.actor(h))).squeeze(-1)

    def update(self, batch: dict[str, torch.Tensor], step: int) -> dict[str, float]:
        b = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        obs = self.encode(self.aug(b["obs"].float()))
        with torch.no_grad():
            next_obs = self.encode(self.aug(b["next_obs"].float()))
        metrics = self.update_critic(obs, b["action"], b["reward"], b["discount"], next_obs, step)
        metrics.update(self.update_actor(obs.detach(), b["prior_action"], step, b["action"], b.get("succeeded")))
        with torch.no_grad():  # Polyak-averaged target critic
            for p, tp in zip(self.critic.parameters(), self.critic_target.parameters()):
                tp.lerp_(p, self.cfg.critic_target_tau)
        return metrics

    def update_critic(self, obs, action, reward, discount, next_obs, step) -> dict[str, float]:
        with torch.no_grad(), self.autocast():
            next_action = sample_action(self.actor(next_obs), self.std(step), self.cfg.stddev_clip)
            target_q = reward + discount * torch.min(*self.critic_target(next_obs, next_action)).float()
        with self.autocast():
            q1, q2 = (q.float() for q in self.critic(obs, action))
        loss = F.mse_loss(q1, target_q) + F.mse_loss(q2, target_q)
        if self.encoder_opt is not None:
            self.encoder_opt.zero_grad(set_to_none=True)
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()  # the encoder learns through the critic only
        self.critic_opt.step()
        if self.encoder_opt is not None:
            self.encoder_opt.step()
        return {"critic_loss": loss.item(), "q": q1.mean().item(), "target_q": target_q.mean().item()}

    def update_actor(self, obs, prior_action, step, taken=None, succeeded=None) -> dict[str, float]:
        """`taken`, `succeeded`: the replayed actions and whether their episode succeeded (the
        `success_bc` extension reads them)."""
        with self.autocast(), frozen(self.critic):  # the critic only passes gradients through
            action = sample_action(self.actor(obs), self.std(step), self.cfg.stddev_clip).float()
            q = torch.min(*self.critic(obs, action)).float()
        loss = -q.mean()
        if self.cfg.q_norm:  # extension: the Q term at a fixed scale, whatever the reward's
            loss = loss * self.cfg.q_norm / q.abs().mean().detach().clamp_min(1e-6)
        prior_gap = ((action - prior_action) ** 2).sum(-1).mean()
        if self.cfg.beta:  # FAC: pull the actor toward the policy prior M_pi(s|T)
            loss = loss + self.cfg.beta * prior_gap
        if self.cfg.success_bc and succeeded is not None:  # extension: imitate successful episodes
            m = succeeded.squeeze(-1)
            bc = (m * ((action - taken) ** 2).sum(-1)).sum() / m.sum().clamp_min(1.0)
            loss = loss + self.cfg.success_bc * bc
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.actor_opt.step()
        return {"actor_loss": loss.item(), "prior_gap": prior_gap.item()}

    def modules(self) -> dict[str, nn.Module | torch.optim.Optimizer]:
        mods = {"encoder": self.encoder, "actor": self.actor, "critic": self.critic,
                "critic_target": self.critic_target, "actor_opt": self.actor_opt,
                "critic_opt": self.critic_opt}  # fmt: skip
        if self.encoder_opt is not None:
            mods["encoder_opt"] = self.encoder_opt
        return mods

    def state_dict(self) -> dict:
        return {name: m.state_dict() for name, m in self.modules().items()}

    def load_state_dict(self, state: dict) -> None:
        mods = self.modules()
        if set(state) != set(mods):
            raise ValueError(f"agent checkpoint has parts {sorted(state)}, expected {sorted(mods)}")
        for name, m in mods.items():
            m.load_state_dict(state[name])
