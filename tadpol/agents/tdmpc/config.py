"""The RLlib config of TD-MPC's hyperparameters (tadpol.agents.tdmpc.presets: TDMPCPreset, the
tdmpc / dog / small presets).

`TDMPCConfig` is an `AlgorithmConfig` whose `.training(...)` takes every preset field by name
(`config.training(horizon=3, num_samples=64)`); `config.preset()` reads them back. RLlib's own
fields carry the ones it knows: lr, gamma (= discount), grad_clip, train_batch_size_per_learner
(= batch_size), rollout_fragment_length.
"""

from __future__ import annotations

from ray.rllib.algorithms.algorithm_config import AlgorithmConfig, NotProvided
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from tadpol.agents.tdmpc.presets import DOG, PRESET_FIELDS, PRESETS, SMALL, TDMPC_V1, TDMPCPreset, preset
from tadpol.errors import TadpolError

__all__ = ["DOG", "PRESET_FIELDS", "PRESETS", "SMALL", "TDMPC_V1", "TDMPCConfig", "TDMPCPreset", "preset",
           "tdmpc_config"]


class TDMPCConfig(AlgorithmConfig):
    """RLlib config of the TD-MPC algorithm (tadpol.agents.tdmpc.tdmpc.TDMPC)."""

    def __init__(self, algo_class=None):
        from tadpol.agents.tdmpc.tdmpc import TDMPC

        super().__init__(algo_class=algo_class or TDMPC)
        for name, value in TDMPC_V1.to_dict().items():
            setattr(self, name, value)
        self.lr = TDMPC_V1.lr
        self.gamma = TDMPC_V1.discount
        self.grad_clip = TDMPC_V1.grad_clip
        self.grad_clip_by = "global_norm"
        self.train_batch_size_per_learner = TDMPC_V1.batch_size
        self.rollout_fragment_length = TDMPC_V1.rollout_steps
        self.num_env_runners = 0
        self.batch_mode = "truncate_episodes"
        # Actions live in [-1, 1] in the model and the replay; RLlib maps them to the env's box.
        self.normalize_actions = True
        self.clip_actions = False
        self.store_buffer_in_checkpoints = False
        from tadpol.agents.tdmpc.runner import TDMPCEnvRunner

        self.env_runner_cls = TDMPCEnvRunner

    def training(self, **kwargs) -> TDMPCConfig:
        """RLlib's training() plus every TDMPCPreset field by name."""
        own = {k: kwargs.pop(k) for k in list(kwargs) if k in PRESET_FIELDS}
        store = kwargs.pop("store_buffer_in_checkpoints", NotProvided)
        super().training(**kwargs)
        own = {k: v for k, v in own.items() if v is not NotProvided}
        for name, value in own.items():
            setattr(self, name, value)
        # Keep RLlib's names and ours in agreement.
        if "lr" in own:
            self.lr = own["lr"]
        if "discount" in own:
            self.gamma = own["discount"]
        elif "gamma" in kwargs:
            self.discount = self.gamma
        if "grad_clip" in own:
            self.grad_clip = own["grad_clip"]
        if "batch_size" in own:
            self.train_batch_size_per_learner = own["batch_size"]
        if "rollout_steps" in own:
            self.rollout_fragment_length = own["rollout_steps"]
        if "num_envs" in own:
            self.num_envs_per_env_runner = own["num_envs"]
        if store is not NotProvided:
            self.store_buffer_in_checkpoints = bool(store)
        return self

    def preset(self) -> TDMPCPreset:
        """The hyperparameters as a TDMPCPreset (RLlib's own fields win where both exist)."""
        values = {name: getattr(self, name) for name in PRESET_FIELDS}
        values.update(lr=self.lr, discount=self.gamma, grad_clip=self.grad_clip,
                      batch_size=self.train_batch_size_per_learner,
                      num_envs=self.num_envs_per_env_runner)
        if isinstance(self.rollout_fragment_length, int):
            values["rollout_steps"] = self.rollout_fragment_length
        return TDMPCPreset.from_dict(values)

    def get_default_rl_module_spec(self) -> RLModuleSpec:
        from tadpol.agents.tdmpc.module import TDMPCTorchRLModule

        return RLModuleSpec(module_class=TDMPCTorchRLModule)

    @property
    def _model_config_auto_includes(self) -> dict:
        # The module builds from the preset: every field reaches its model_config.
        return dict(super()._model_config_auto_includes, **self.preset().to_dict())

    def get_default_learner_class(self):
        if self.framework_str != "torch":
            raise TadpolError("the TD-MPC learner is torch only")
        from tadpol.agents.tdmpc.learner import TDMPCTorchLearner

        return TDMPCTorchLearner

    def validate(self) -> None:
        super().validate()
        self.preset()  # range checks
        if self.num_learners > 1:
            raise TadpolError("TD-MPC trains on one learner (num_learners 0 or 1)")


def tdmpc_config(env: str, env_config: dict, hp: TDMPCPreset, seed: int, callbacks=None,
                 num_gpus_per_learner: float = 0, num_gpus_per_env_runner: float = 0) -> TDMPCConfig:
    """The RLlib config for one run: env `env` (a registered name or gymnasium id)."""
    config = (
        TDMPCConfig()
        .environment(env, env_config=dict(env_config))
        .framework("torch")
        .env_runners(num_env_runners=hp.num_env_runners, num_envs_per_env_runner=hp.num_envs,
                     rollout_fragment_length=hp.rollout_steps, explore=True,
                     num_gpus_per_env_runner=num_gpus_per_env_runner,
                     num_cpus_per_env_runner=1)
        # One local learner (in the driver), on the GPU when num_gpus_per_learner > 0.
        .learners(num_learners=0, num_gpus_per_learner=num_gpus_per_learner)
        .training(**hp.to_dict())
        .debugging(seed=seed)
    )
    if callbacks is not None:
        config.callbacks(callbacks)
    return config
