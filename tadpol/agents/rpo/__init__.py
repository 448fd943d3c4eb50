"""RPO (Robust Policy Optimization) = PPO with a perturbed mean in the update, on RLlib 2.60.

presets.py  RPOPreset (every hyperparameter; CLEANRL), the presets; no RLlib
config.py   RPOConfig, rpo_config()
module.py   RPOTorchModule: separate 64-64 tanh actor and critic, state-independent log-std
learner.py  RPOTorchLearner: CleanRL's advantages, clipped losses, Adam eps, lean update loop
runner.py   FastEnvRunner: RLlib episodes without per-step connectors; obs/reward normalisers
agent.py    the `rpo` and `ppo` agents (tadpol.agents.base.Agent): settings, build, evaluation
policy.py   a trained run's deterministic policy; video.py its video (`tadpol video`)
"""

from tadpol.agents.rpo.presets import AGENTS, CLEANRL, PRESETS, RPOPreset, preset

__all__ = ["AGENTS", "CLEANRL", "PRESETS", "RPOConfig", "RPOPreset", "preset", "rpo_config"]


def __getattr__(name):
    # The RLlib side is imported on first use: the presets (and the agent registry) stay light.
    if name in ("RPOConfig", "rpo_config"):
        from tadpol.agents.rpo import config

        return getattr(config, name)
    raise AttributeError(name)
