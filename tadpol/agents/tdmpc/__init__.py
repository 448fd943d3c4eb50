"""TD-MPC (Hansen, Wang & Su 2022) as a custom RLlib algorithm on the new API stack.

    from tadpol.agents.tdmpc import TDMPCConfig, preset
    algo = (TDMPCConfig().environment("Pendulum-v1").training(**preset("small").to_dict())
            .build_algo())
    algo.train()

Parts: `presets.py` (TDMPCPreset: every hyperparameter; the tdmpc / dog / small presets; no
RLlib), `config.py` (TDMPCConfig), `world_model.py` (encode, next, reward, pi, Q, EMA targets), `planner.py` (the
MPPI planning math, pure torch), `module.py` (TDMPCTorchRLModule: planning in the exploration /
inference forward, warm start as recurrent state), `learner.py` (TDMPCTorchLearner: the losses),
`replay.py` (B x H sequence replay), `tdmpc.py` (TDMPC.training_step), `evaluate.py` (evaluation
with several tasks' ground-truth rewards, videos), `agent.py` (the `tdmpc` agent of
tadpol.agents.base: settings, build, metrics rows, evaluation, video), `train.py` (the paper's Dog
experiments; train_tdmpc, the one training loop of tadpol.agents.train for TD-MPC settings).
"""

from tadpol.agents.tdmpc.presets import DOG, PRESETS, SMALL, TDMPC_V1, TDMPCPreset, preset

__all__ = ["TDMPCConfig", "TDMPCPreset", "PRESETS", "DOG", "SMALL", "TDMPC_V1", "preset",
           "train_tdmpc", "TDMPC"]


def __getattr__(name):
    # The RLlib side is imported on first use: the presets (and the agent registry) stay light.
    if name == "TDMPCConfig":
        from tadpol.agents.tdmpc.config import TDMPCConfig

        return TDMPCConfig
    if name == "train_tdmpc":
        from tadpol.agents.tdmpc.train import train_tdmpc

        return train_tdmpc
    if name == "TDMPC":
        from tadpol.agents.tdmpc.tdmpc import TDMPC

        return TDMPC
    raise AttributeError(name)
