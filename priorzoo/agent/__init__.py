"""Agents (each registers itself with `register_agent`) and the replay they learn from."""

from priorzoo.agent import drqv2, sac  # noqa: F401  (register the agents)
from priorzoo.agent.base import AGENTS, Agent, Batch, agent_entry, make_agent, register_agent

__all__ = ["AGENTS", "Agent", "Batch", "agent_entry", "make_agent", "register_agent"]
