"""A trained run's policy, acting deterministically, whatever its agent (for given-policy rollouts)."""

from __future__ import annotations

from pathlib import Path


def trained_policy(run_dir: Path):
    """A context manager yielding (settings, act) for RUN_DIR's newest checkpoint (the run's agent's
    Agent.policy); `act(obs) -> action` is its deterministic policy."""
    from tadpol.agents.registry import agent_named
    from tadpol.agents.train import read_settings

    return agent_named(read_settings(run_dir).agent).policy(Path(run_dir))
