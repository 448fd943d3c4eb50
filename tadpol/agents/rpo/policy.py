"""An RPO/PPO run's trained policy, acting deterministically: for videos and given-policy rollouts."""

from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path

import numpy as np

from tadpol.errors import TadpolError


@contextlib.contextmanager
def trained_policy(run_dir: Path):
    """Yield (settings, act) for RUN_DIR's newest checkpoint; `act(obs) -> action` is the
    deterministic policy (observation normaliser applied, actions clipped to the env's bounds)."""
    from tadpol.agents.rpo.agent import build_algorithm
    from tadpol.agents.train import ensure_ray, latest_checkpoint, read_settings, restore_checkpoint

    run_dir = Path(run_dir)
    settings = read_settings(run_dir)
    checkpoint = latest_checkpoint(run_dir)
    if checkpoint is None:
        raise TadpolError(f"{run_dir} has no checkpoint to act with")
    ensure_ray()
    # Acting needs no reward service.
    algo = build_algorithm(dataclasses.replace(settings, use_service=False))
    try:
        restore_checkpoint(algo, checkpoint, resuming=False)
        runner = algo.env_runner
        rng = np.random.default_rng(0)

        def act(obs):
            norm = runner.obs_normalizer(np.asarray(obs)[None], update=False)
            action, _, _ = runner.module.act(norm, False, rng)
            return np.clip(action[0], runner._low, runner._high)

        yield settings, act
    finally:
        algo.stop()
