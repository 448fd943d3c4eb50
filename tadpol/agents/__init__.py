"""Policies trained from text: RLlib agents (RPO/PPO, TD-MPC) with relabelled rewards.

    from tadpol.agents import RunSettings, train
    settings = RunSettings.create(env="hopper", reward="gt", prompt=None, steps=1_000_000, seed=1)
    train(settings, "runs/hopper-gt")

Parts: `base.py` (the Agent interface) and `registry.py` (AGENTS, agent_named: the one place
the agents are named), `rpo/` and `tdmpc/` (each agent's presets, RLlib algorithm, evaluation and
video), `relabel.py` (the on_sample_end text-reward relabeller), `normalize.py` (CleanRL's
running normalisers), `metrics.py` (per-iteration rows, TensorBoard), `train.py` (RunSettings,
the run folder, checkpoints, resume, the one training loop), `commands.py` (`tadpol train`,
`tadpol video`).
"""

import tadpol.envs  # noqa: F401  (chooses the GL backend before RLlib or gymnasium import mujoco)
from tadpol.agents.train import RunSettings, train

__all__ = ["RunSettings", "train", "build_algorithm", "RewardRelabeler", "relabel_callback",
           "episode_key"]


def __getattr__(name):
    # Imported on first use, so that the registry and the presets load without RLlib.
    if name == "build_algorithm":
        from tadpol.agents.rpo import agent as module
    elif name in ("RewardRelabeler", "relabel_callback", "episode_key"):
        from tadpol.agents import relabel as module
    else:
        raise AttributeError(name)
    return getattr(module, name)
