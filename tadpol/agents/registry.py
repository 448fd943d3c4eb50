"""Every agent, registered once: `--agent`, RunSettings.agent and a sweep's `agent:` name one of
these, and everything that depends on the agent asks its object (tadpol.agents.base.Agent).

Light to import (no RLlib): the presets and names are read without building anything.
"""

from __future__ import annotations

from tadpol.agents.base import Agent
from tadpol.agents.rpo.agent import PPO, RPO
from tadpol.agents.tdmpc.agent import TDMPC
from tadpol.errors import choices_error

AGENTS: dict[str, Agent] = {agent.name: agent for agent in (RPO, PPO, TDMPC)}
AGENT_NAMES = tuple(AGENTS)


def agent_named(name: str) -> Agent:
    """The registered agent `name`, or one line listing the registered names."""
    if name not in AGENTS:
        raise choices_error("agent", name, AGENTS)
    return AGENTS[name]
