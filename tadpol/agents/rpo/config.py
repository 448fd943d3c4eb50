"""The RLlib config RPO's hyperparameters become.

`rpo_config()` turns a preset (tadpol.agents.rpo.presets) into an `RPOConfig` (RLlib's PPOConfig
with the RPO module, CleanRL's learner and the lean env runner).
"""

from __future__ import annotations

from ray.rllib.algorithms.algorithm_config import NotProvided
from ray.rllib.algorithms.ppo import PPO, PPOConfig
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from tadpol.agents.rpo.presets import AGENTS, CLEANRL, PRESETS, RPOPreset, preset
from tadpol.errors import TadpolError

__all__ = ["AGENTS", "CLEANRL", "PRESETS", "RPOConfig", "RPOPreset", "preset", "rpo_config", "lr_schedule"]


class RPOConfig(PPOConfig):
    """PPOConfig with RPO's module, CleanRL's learner, the lean env runner and normalisers."""

    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class or PPO)
        from tadpol.agents.rpo.runner import FastEnvRunner

        self.normalize_observations = True
        self.observation_clip = 10.0
        self.normalize_rewards = True
        self.reward_clip = 10.0
        self.env_runner_cls = FastEnvRunner
        self.num_env_runners = 0

    def get_default_rl_module_spec(self) -> RLModuleSpec:
        from tadpol.agents.rpo.module import RPOTorchModule

        return RLModuleSpec(module_class=RPOTorchModule)

    def get_default_learner_class(self):
        if self.framework_str != "torch":
            raise TadpolError("the RPO learner is torch only")
        from tadpol.agents.rpo.learner import RPOTorchLearner

        return RPOTorchLearner

    def normalization(self, *, observations=NotProvided, observation_clip=NotProvided,
                      rewards=NotProvided, reward_clip=NotProvided) -> RPOConfig:
        """CleanRL's normalisation wrappers, applied by the env runner (see runner.py)."""
        if observations is not NotProvided:
            self.normalize_observations = bool(observations)
        if observation_clip is not NotProvided:
            self.observation_clip = float(observation_clip)
        if rewards is not NotProvided:
            self.normalize_rewards = bool(rewards)
        if reward_clip is not NotProvided:
            self.reward_clip = float(reward_clip)
        return self

    def validate(self) -> None:
        super().validate()
        if self.num_env_runners != 0:
            raise TadpolError("RPOConfig samples on the local env runner only (num_env_runners=0): "
                              "its normaliser statistics are not merged across runners")


def lr_schedule(hp: RPOPreset, total_steps: int):
    """Linear annealing from lr at step 0 to 0 at `total_steps` (CleanRL's per-iteration
    schedule: iteration k trains with lr * (1 - (k - 1) * batch / total))."""
    if not hp.anneal_lr:
        return hp.learning_rate
    return [[0, hp.learning_rate], [max(int(total_steps), 1), 0.0]]


def rpo_config(env: str, env_config: dict, hp: RPOPreset, total_steps: int, seed: int,
               callbacks=None, keep_last_batch: bool = False) -> RPOConfig:
    """The RLlib config for one run: env `env` (a registered name) with `env_config`."""
    config = (
        RPOConfig()
        .environment(env, env_config=dict(env_config))
        .framework("torch")
        .env_runners(num_env_runners=0, num_envs_per_env_runner=hp.num_envs,
                     rollout_fragment_length=hp.rollout_steps, batch_mode="truncate_episodes",
                     explore=True)
        .learners(num_learners=0)
        .training(
            lr=lr_schedule(hp, total_steps), gamma=hp.gamma, lambda_=hp.gae_lambda,
            train_batch_size_per_learner=hp.batch_size, minibatch_size=hp.minibatch_size,
            num_epochs=hp.update_epochs, shuffle_batch_per_epoch=True, clip_param=hp.clip_coef,
            vf_loss_coeff=hp.vf_coef, entropy_coeff=hp.entropy_coef, grad_clip=hp.max_grad_norm,
            grad_clip_by="global_norm", use_kl_loss=False, kl_coeff=0.0,
            learner_config_dict={"adam_eps": hp.adam_eps, "clip_value_loss": hp.clip_value_loss,
                                 "keep_last_batch": keep_last_batch,
                                 "torch_threads": hp.torch_threads},
        )
        .rl_module(model_config={"hidden": list(hp.hidden), "rpo_alpha": hp.rpo_alpha})
        .normalization(observations=hp.normalize_observations,
                       observation_clip=hp.observation_clip,
                       rewards=hp.normalize_rewards, reward_clip=hp.reward_clip)
        .debugging(seed=seed)
    )
    if callbacks is not None:
        config.callbacks(callbacks)
    return config
