"""Every RPO hyperparameter in one place (`RPOPreset`) and the presets (no RLlib here).

`CLEANRL` is CleanRL's `rpo_continuous_action.py` as the paper ran it (1M steps per task;
the paper kept CleanRL's standard hyperparameters and RPO alpha 0.5).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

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
