"""RPO (Robust Policy Optimization) = PPO with a perturbed mean in the update, on RLlib 2.60.

config.py   RPOPreset (every hyperparameter; CLEANRL), RPOConfig, rpo_config()
module.py   RPOTorchModule: separate 64-64 tanh actor and critic, state-independent log-std
learner.py  RPOTorchLearner: CleanRL's advantages, clipped losses, Adam eps, lean update loop
runner.py   FastEnvRunner: RLlib episodes without per-step connectors; obs/reward normalisers
"""

from tadpol.agents.rpo.config import AGENTS, CLEANRL, PRESETS, RPOConfig, RPOPreset, preset, rpo_config

__all__ = ["AGENTS", "CLEANRL", "PRESETS", "RPOConfig", "RPOPreset", "preset", "rpo_config"]
