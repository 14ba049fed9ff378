"""SAC (Haarnoja et al., 2018) with FAC's policy term: a second agent for the state observation.

A tanh-squashed Gaussian actor, twin critics with a Polyak target, and a learned entropy
temperature aiming at an entropy of -A. FAC's change is the same as in `drqv2.py`: the actor
loss adds `beta * ||a - M_pi(s)||^2` for the sampled action a; the reward comes from the
priors through the replay. It exists to show (and test) that the trainer runs any agent of the
`priorzoo.agent.base.Agent` protocol: `--method sac-fac`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from priorzoo.agent.base import register_agent
from priorzoo.agent.drqv2 import adam, frozen, mlp, orthogonal_init, resolve_device


@dataclass
class SACConfig:
    obs: str = "state"
    lr: float = 3e-4
    hidden_dim: int = 256
    critic_target_tau: float = 0.005
    init_temperature: float = 0.1
    num_expl_steps: int = 2000  # uniform random actions before this agent step
    beta: float = 1.0  # FAC: weight of ||a - M_pi(s)||^2 in the actor loss; 0 = no policy prior
    device: str = "auto"


LOG_STD_RANGE = (-5.0, 2.0)


class GaussianActor(nn.Module):
    def __init__(self, obs_dim: int, action_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.net = mlp(obs_dim, hidden_dim, 2 * action_dim)
        self.apply(orthogonal_init)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(a sampled action, its log-probability (B, 1), the mean action), all squashed by tanh."""
        mu, log_std = self.net(obs).chunk(2, dim=-1)
        low, high = LOG_STD_RANGE
        log_std = low + 0.5 * (high - low) * (torch.tanh(log_std) + 1.0)
        u = mu + log_std.exp() * torch.randn_like(mu)
        # log N(u; mu, std) minus the log-determinant of tanh's Jacobian (a numerically stable form)
        logp = (-0.5 * ((u - mu) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1, keepdim=True)
        logp = logp - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1, keepdim=True)
        return torch.tanh(u), logp, torch.tanh(mu)


class TwinQ(nn.Module):
    def __init__(self, obs_dim: int, action_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.q1 = mlp(obs_dim + action_dim, hidden_dim, 1)
        self.q2 = mlp(obs_dim + action_dim, hidden_dim, 1)
        self.apply(orthogonal_init)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, action], dim=-1)
        return torch.min(self.q1(x), self.q2(x))

    def both(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([obs, action], dim=-1)
        return self.q1(x), self.q2(x)


@register_agent("sac", config=SACConfig, observations=("state",),
                settable={"lr": (0, None, True), "hidden_dim": (1, None, False),
                          "critic_target_tau": (0, 1, True), "init_temperature": (0, None, True),
                          "num_expl_steps": (0, None, False)})  # fmt: skip
class SACAgent:
    acts_on_prior = False  # the policy prior reaches it through the actor loss only

    def __init__(self, cfg: SACConfig, obs_shape: tuple[int, ...], action_dim: int = 4) -> None:
        if cfg.obs != "state" or len(obs_shape) != 1:
            raise ValueError(f"the sac agent reads a state vector, not obs '{cfg.obs}' of shape {obs_shape}")
        self.cfg, self.action_dim, self.device = cfg, action_dim, resolve_device(cfg.device)
        args = (obs_shape[0], action_dim, cfg.hidden_dim)
        self.actor = GaussianActor(*args).to(self.device)
        self.critic = TwinQ(*args).to(self.device)
        self.critic_target = TwinQ(*args).to(self.device)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.log_temperature = nn.Parameter(torch.tensor(math.log(cfg.init_temperature), device=self.device))
        self.target_entropy = -float(action_dim)
        self.actor_opt = adam(self.actor.parameters(), cfg.lr)
        self.critic_opt = adam(self.critic.parameters(), cfg.lr)
        self.temperature_opt = adam([self.log_temperature], cfg.lr)
        self.acted_on_prior = False

    @torch.no_grad()
    def act(self, obs, step: int, eval_mode: bool, prior_action=None):
        if not eval_mode and step < self.cfg.num_expl_steps:
            return torch.empty(self.action_dim).uniform_(-1.0, 1.0).numpy()
        action, _, mean = self.actor(torch.as_tensor(obs, device=self.device).float().unsqueeze(0))
        return (mean if eval_mode else action)[0].cpu().numpy()

    @torch.no_grad()
    def value(self, obs: torch.Tensor) -> torch.Tensor:
        obs = obs.to(self.device).float()
        return self.critic(obs, self.actor(obs)[2]).squeeze(-1)

    def update(self, batch: dict[str, torch.Tensor], step: int) -> dict[str, float]:
        b = {k: v.to(self.device).float() for k, v in batch.items()}
        temperature = self.log_temperature.exp().detach()
        with torch.no_grad():
            next_action, next_logp, _ = self.actor(b["next_obs"])
            soft_v = self.critic_target(b["next_obs"], next_action) - temperature * next_logp
            target_q = b["reward"] + b["discount"] * soft_v
        q1, q2 = self.critic.both(b["obs"], b["action"])
        critic_loss = F.mse_loss(q1, target_q) + F.mse_loss(q2, target_q)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        action, logp, _ = self.actor(b["obs"])
        with frozen(self.critic):
            q = self.critic(b["obs"], action)
        prior_gap = ((action - b["prior_action"]) ** 2).sum(-1).mean()
        actor_loss = (temperature * logp - q).mean() + self.cfg.beta * prior_gap  # FAC: the prior term
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()

        temperature_loss = -(self.log_temperature * (logp.detach() + self.target_entropy)).mean()
        self.temperature_opt.zero_grad(set_to_none=True)
        temperature_loss.backward()
        self.temperature_opt.step()
        with torch.no_grad():
            for p, tp in zip(self.critic.parameters(), self.critic_target.parameters()):
                tp.lerp_(p, self.cfg.critic_target_tau)
        return {"critic_loss": critic_loss.item(), "q": q1.mean().item(), "actor_loss": actor_loss.item(),
                "prior_gap": prior_gap.item(), "temperature": temperature.item()}  # fmt: skip

    def parts(self) -> dict:
        return {"actor": self.actor, "critic": self.critic, "critic_target": self.critic_target,
                "actor_opt": self.actor_opt, "critic_opt": self.critic_opt,
                "temperature_opt": self.temperature_opt}  # fmt: skip

    def state_dict(self) -> dict:
        return {**{name: m.state_dict() for name, m in self.parts().items()},
                "log_temperature": self.log_temperature.detach().clone()}  # fmt: skip

    def load_state_dict(self, state: dict) -> None:
        expected = set(self.parts()) | {"log_temperature"}
        if set(state) != expected:
            raise ValueError(f"agent checkpoint has parts {sorted(state)}, expected {sorted(expected)}")
        for name, m in self.parts().items():
            m.load_state_dict(state[name])
        with torch.no_grad():
            self.log_temperature.copy_(state["log_temperature"])
