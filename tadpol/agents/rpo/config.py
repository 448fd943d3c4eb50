"""Every RPO hyperparameter in one place, and the RLlib config they become.

`CLEANRL` is CleanRL's `rpo_continuous_action.py` as the paper ran it (1M steps per task;
the paper kept CleanRL's standard hyperparameters and RPO alpha 0.5). `rpo_config()` turns a
preset into an `RPOConfig` (RLlib's PPOConfig with the RPO module, CleanRL's learner and the
lean env runner).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ray.rllib.algorithms.algorithm_config import NotProvided
from ray.rllib.algorithms.ppo import PPO, PPOConfig
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from tadpol.errors import TadpolError, choices_error


@dataclass(frozen=True)
class RPOPreset:
    """PPO/RPO hyperparameters (defaults: CleanRL's rpo_continuous_action.py)."""

    num_envs: int = 1
    """parallel envs in the (single, local) env runner"""
    rollout_steps: int = 2048
    """env steps per env per iteration (the batch is num_envs * rollout_steps)"""
    learning_rate: float = 3e-4
    """Adam learning rate at step 0"""
    anneal_lr: bool = True
    """anneal the learning rate linearly to 0 at the run's last step"""
    adam_eps: float = 1e-5
    """Adam epsilon"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    minibatch_size: int = 64
    """rows per gradient step (2048 / 64 = 32 minibatches)"""
    update_epochs: int = 10
    """passes over each batch"""
    clip_coef: float = 0.2
    """PPO ratio clip, also the value clip around V_old"""
    clip_value_loss: bool = True
    """clip the value loss around the old values (CleanRL's clip_vloss)"""
    entropy_coef: float = 0.0
    """entropy bonus weight"""
    vf_coef: float = 0.5
    """value loss weight"""
    max_grad_norm: float = 0.5
    """global gradient-norm clip (actor and critic together)"""
    rpo_alpha: float = 0.5
    """RPO: Uniform(-alpha, alpha) added to the action mean in the update; 0 = PPO"""
    hidden: tuple[int, ...] = (64, 64)
    """tanh layers of the actor and of the (separate) critic"""
    normalize_observations: bool = True
    """running mean/std observation normalisation"""
    observation_clip: float = 10.0
    """clip normalised observations to +-this"""
    normalize_rewards: bool = True
    """scale rewards by the running std of the discounted return (gamma)"""
    reward_clip: float = 10.0
    """clip normalised rewards to +-this"""
    torch_threads: int = 1
    """torch intra-op threads in the learner process: with 64-wide layers one thread is fastest,
    and two threads on a 2-core machine whose other core is busy run ~100x slower (measured)"""

    def __post_init__(self):
        for name in ("num_envs", "rollout_steps", "minibatch_size", "update_epochs"):
            if int(getattr(self, name)) < 1:
                raise TadpolError(f"preset {name} must be at least 1, got {getattr(self, name)}")
        if self.rpo_alpha < 0:
            raise TadpolError(f"rpo_alpha must be >= 0, got {self.rpo_alpha}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.rollout_steps

    def replace(self, **changes) -> RPOPreset:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["hidden"] = list(self.hidden)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> RPOPreset:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise TadpolError(f"unknown RPO hyperparameter(s) {', '.join(unknown)}")
        return cls(**data)


CLEANRL = RPOPreset()
PRESETS = {"cleanrl": CLEANRL}
# `--agent ppo` is RPO with alpha 0; `--agent rpo` keeps the preset's alpha (CleanRL's 0.5).
AGENTS = ("rpo", "ppo")


def preset(name: str, agent: str = "rpo") -> RPOPreset:
    if name not in PRESETS:
        raise choices_error("preset", name, PRESETS)
    if agent not in AGENTS:
        raise choices_error("agent", agent, AGENTS)
    chosen = PRESETS[name]
    return chosen.replace(rpo_alpha=0.0) if agent == "ppo" else chosen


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
