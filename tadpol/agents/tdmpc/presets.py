"""Every TD-MPC hyperparameter in one place (`TDMPCPreset`), and the presets (no RLlib here).

Presets:
  tdmpc  TD-MPC v1's defaults (Hansen, Wang & Su 2022, `default.yaml`) for state-based DMControl
  dog    the TD-MPC paper's dog settings: batch 2048, lr 3e-4, latent 100, 8 planning iterations,
         512 samples, 64 elites, horizon 5, action repeat 2, 5000 seed steps
  small  a CPU-sized model and planner for plumbing runs and CPU experiments (2 cores)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from tadpol.errors import TadpolError, choices_error


@dataclass(frozen=True)
class TDMPCPreset:
    """TD-MPC hyperparameters (defaults: TD-MPC v1's default.yaml)."""

    # --- model -----------------------------------------------------------------------------------
    latent_dim: int = 50
    """size of the latent state z"""
    mlp_dim: int = 512
    """hidden width of dynamics, reward, policy and Q MLPs"""
    enc_dim: int = 256
    """hidden width of the encoder"""
    # --- planning ----------------------------------------------------------------------------------
    horizon: int = 5
    """planning horizon, also the length of the training sequences"""
    horizon_warmup: int = 25_000
    """agent steps over which the planning horizon grows linearly from 1 to `horizon` (0: off)"""
    iterations: int = 6
    """planner iterations per agent step"""
    num_samples: int = 512
    """Gaussian action sequences per planner iteration"""
    num_elites: int = 64
    """elite sequences per iteration"""
    mixture_coef: float = 0.05
    """fraction of num_samples drawn from the policy prior instead"""
    temperature: float = 0.5
    """elite weights exp(temperature * (G - max G))"""
    momentum: float = 0.1
    """weight of the previous mean in the planner's mean update"""
    min_std: float = 0.05
    """noise of the policy prior (planner samples and TD targets)"""
    max_std: float = 2.0
    """std of the planner's first iteration"""
    std_start: float = 0.5
    """exploration / planner std floor at step 0 ..."""
    std_end: float = 0.05
    """... annealed linearly to this ..."""
    std_steps: int = 25_000
    """... over this many agent steps"""
    # --- learning ------------------------------------------------------------------------------------
    batch_size: int = 512
    """sequences per gradient step"""
    lr: float = 1e-3
    """Adam learning rate (model and policy)"""
    discount: float = 0.99
    """gamma"""
    rho: float = 0.5
    """temporal weight rho^t of the losses along the horizon"""
    consistency_coef: float = 2.0
    """latent consistency loss weight"""
    reward_coef: float = 0.5
    """reward loss weight"""
    value_coef: float = 0.1
    """TD value loss weight"""
    tau: float = 0.01
    """EMA rate of the target encoder and target Qs"""
    target_update_every: int = 2
    """gradient steps between EMA updates (TD-MPC v1's update_freq)"""
    grad_clip: float = 10.0
    """gradient-norm clip, per optimiser (model, policy)"""
    seed_steps: int = 5_000
    """agent steps of uniform random actions before planning and learning start"""
    pretrain_updates: int = -1
    """gradient steps right after the seed steps (-1: as many as seed_steps, TD-MPC v1)"""
    updates_per_step: float = 1.0
    """gradient steps per agent step after the seed steps"""
    buffer_capacity: int = 1_000_000
    """replay capacity in agent steps"""
    # --- sampling ------------------------------------------------------------------------------------
    action_repeat: int = 2
    """env option for the dog (agent step = this many control steps); ignored by other envs"""
    rollout_steps: int = 500
    """agent steps per env per iteration: updates follow each chunk (v1: one dog episode)"""
    num_env_runners: int = 0
    """remote env runners (0: the local one samples)"""
    num_envs: int = 1
    """envs per env runner"""
    max_update_rows: int = 32_768
    """sequences per learner call (a memory cap: calls of several gradient steps each)"""
    torch_threads: int = 1
    """torch threads in the driver / learner process"""

    def __post_init__(self):
        for name in ("latent_dim", "mlp_dim", "enc_dim", "horizon", "iterations", "num_samples",
                     "num_elites", "batch_size", "target_update_every", "rollout_steps",
                     "num_envs", "buffer_capacity", "max_update_rows", "torch_threads",
                     "action_repeat"):
            if int(getattr(self, name)) < 1:
                raise TadpolError(f"TD-MPC {name} must be at least 1, got {getattr(self, name)}")
        if not 0 <= self.mixture_coef < 1:
            raise TadpolError(f"mixture_coef must be in [0, 1), got {self.mixture_coef}")
        if self.seed_steps < 0 or self.num_env_runners < 0 or self.updates_per_step < 0:
            raise TadpolError("seed_steps, num_env_runners and updates_per_step must be >= 0")
        if self.max_update_rows < self.batch_size:
            object.__setattr__(self, "max_update_rows", self.batch_size)

    @property
    def num_pi_trajs(self) -> int:
        return int(self.mixture_coef * self.num_samples)

    @property
    def first_updates(self) -> int:
        return self.seed_steps if self.pretrain_updates < 0 else self.pretrain_updates

    def planner_settings(self):
        from tadpol.agents.tdmpc.planner import PlannerSettings

        # num_pi_trajs is a property (mixture_coef x num_samples); the rest are fields of both.
        return PlannerSettings(**{f.name: getattr(self, f.name) for f in dataclasses.fields(PlannerSettings)})

    def replace(self, **changes) -> TDMPCPreset:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> TDMPCPreset:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise TadpolError(f"unknown TD-MPC hyperparameter(s) {', '.join(unknown)}; "
                              f"known: {', '.join(sorted(names))}")
        return cls(**data)


TDMPC_V1 = TDMPCPreset()
DOG = TDMPC_V1.replace(batch_size=2048, lr=3e-4, latent_dim=100, iterations=8, num_samples=512,
                       num_elites=64, horizon=5, action_repeat=2, seed_steps=5000)
SMALL = TDMPC_V1.replace(latent_dim=32, mlp_dim=128, enc_dim=128, horizon=3, horizon_warmup=0,
                         iterations=3, num_samples=64, num_elites=8, mixture_coef=0.1,
                         batch_size=128, lr=1e-3, seed_steps=1000, pretrain_updates=200,
                         std_steps=5_000, buffer_capacity=200_000, rollout_steps=250)
PRESETS = {"tdmpc": TDMPC_V1, "dog": DOG, "small": SMALL}


def preset(name: str) -> TDMPCPreset:
    if name not in PRESETS:
        raise choices_error("TD-MPC preset", name, PRESETS)
    return PRESETS[name]


PRESET_FIELDS = tuple(f.name for f in dataclasses.fields(TDMPCPreset))
