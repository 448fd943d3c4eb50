"""Scoring one dog rollout with several tasks' ground-truth rewards equals running those tasks."""

from __future__ import annotations

import numpy as np

import tadpol.envs
from tadpol.agents.tdmpc.evaluate import tap_dog_rewards


def _play(env, actions, seed=3):
    env.reset(seed=seed)
    total = 0.0
    for a in actions:
        _, r, terminated, truncated, _ = env.step(a)
        total += r
    return total


def test_tapped_task_rewards_equal_each_tasks_own_env():
    actions = np.random.default_rng(0).uniform(-1, 1, size=(40, 38)).astype(np.float32)
    run = tadpol.envs.make("dog-run", action_repeat=2)
    walk = tadpol.envs.make("dog-walk", action_repeat=2)
    stand = tadpol.envs.make("dog-stand", action_repeat=2)
    try:
        tap = tap_dog_rewards(run)
        run_total = _play(run, actions)
        tapped = dict(tap.totals)
        assert np.isclose(tapped["run"], run_total, rtol=1e-6, atol=1e-9)
        assert np.isclose(tapped["walk"], _play(walk, actions), rtol=1e-5, atol=1e-6)
        assert np.isclose(tapped["stand"], _play(stand, actions), rtol=1e-5, atol=1e-6)
        assert tapped["stand"] >= tapped["walk"] - 1e-9  # walk = stand x a speed term <= 1
        # A second episode starts the totals afresh.
        _play(run, actions[:5], seed=4)
        assert tap.totals["run"] < tapped["run"] or len(actions) <= 5
    finally:
        for env in (run, walk, stand):
            env.close()
