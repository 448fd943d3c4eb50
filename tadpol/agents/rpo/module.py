"""The RPO policy: CleanRL's separate actor and critic as an RLlib (new API stack) RLModule.

    actor:  obs -> 64 tanh -> 64 tanh -> mu(obs)          (orthogonal init, gains sqrt2, sqrt2, 0.01)
    critic: obs -> 64 tanh -> 64 tanh -> V(obs)           (orthogonal init, gains sqrt2, sqrt2, 1.0)
    log_std: one learned vector, independent of the state (starts at 0)

Robust Policy Optimization (Rahman & Xue 2022) is one line in `_forward_train`: the mean the
update's log-probabilities are computed from is mu(obs) + z, z ~ Uniform(-alpha, alpha), drawn
afresh for every minibatch. Sampling and evaluation never see z. alpha = 0 is plain PPO.

The env runner builds this module `inference_only` (no critic) and calls `act()`, a numpy-in,
numpy-out shortcut that skips RLlib's per-step connector pipeline (see runner.py).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.distribution.torch.torch_distribution import TorchDiagGaussian
from ray.rllib.core.rl_module.apis import InferenceOnlyAPI, ValueFunctionAPI
from ray.rllib.core.rl_module.torch import TorchRLModule
from torch import nn

LOG_2PI = math.log(2.0 * math.pi)


def mlp(sizes: list[int], out_gain: float) -> nn.Sequential:
    """Linear-tanh stack with orthogonal weights (gain sqrt 2), zero biases, last gain `out_gain`."""
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        last = i == len(sizes) - 2
        layer = nn.Linear(n_in, n_out)
        nn.init.orthogonal_(layer.weight, out_gain if last else math.sqrt(2.0))
        nn.init.zeros_(layer.bias)
        layers.append(layer)
        if not last:
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class RPOTorchModule(TorchRLModule, ValueFunctionAPI, InferenceOnlyAPI):
    """model_config keys: `hidden` (default [64, 64]), `rpo_alpha` (default 0.5)."""

    def setup(self):
        obs_dim = int(np.prod(self.observation_space.shape))
        self.action_dim = int(np.prod(self.action_space.shape))
        hidden = list(self.model_config.get("hidden", [64, 64]))
        self.rpo_alpha = float(self.model_config.get("rpo_alpha", 0.5))
        self.actor_mean = mlp([obs_dim, *hidden, self.action_dim], out_gain=0.01)
        self.actor_logstd = nn.Parameter(torch.zeros(1, self.action_dim))
        if not self.inference_only:
            self.critic = mlp([obs_dim, *hidden, 1], out_gain=1.0)

    # --- RLlib forward passes -------------------------------------------------------------------

    def _dist_inputs(self, mean: torch.Tensor) -> torch.Tensor:
        # TorchDiagGaussian's layout: [mean | log_std] along the last axis.
        return torch.cat([mean, self.actor_logstd.expand_as(mean)], dim=-1)

    def _forward(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        mean = self.actor_mean(batch[Columns.OBS])
        return {Columns.ACTION_DIST_INPUTS: self._dist_inputs(mean)}

    def _forward_train(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        mean = self.actor_mean(batch[Columns.OBS])
        if self.rpo_alpha > 0:  # RPO: perturb the mean in the update only
            mean = mean + torch.empty_like(mean).uniform_(-self.rpo_alpha, self.rpo_alpha)
        return {Columns.ACTION_DIST_INPUTS: self._dist_inputs(mean)}

    def compute_values(self, batch: dict[str, Any], embeddings=None) -> torch.Tensor:
        return self.critic(batch[Columns.OBS]).squeeze(-1)

    def get_non_inference_attributes(self) -> list[str]:
        return ["critic"]

    def get_train_action_dist_cls(self):
        return TorchDiagGaussian

    def get_exploration_action_dist_cls(self):
        return TorchDiagGaussian

    def get_inference_action_dist_cls(self):
        return TorchDiagGaussian

    # --- the env runner's shortcut --------------------------------------------------------------

    @torch.no_grad()
    def act(self, obs: np.ndarray, explore: bool, rng: np.random.Generator):
        """obs float32 [N, obs_dim] -> (actions [N, A], logp [N], dist_inputs [N, 2A]), numpy.

        Exploration samples a ~ N(mu, exp(log_std)^2) with `rng`; otherwise a = mu. logp is the
        Gaussian log-density of a, the number the update's ratio divides by.
        """
        mean = self.actor_mean(torch.from_numpy(obs)).numpy()
        log_std = self.actor_logstd.numpy()
        if explore:
            noise = rng.standard_normal(mean.shape, dtype=np.float32)
            actions = mean + np.exp(log_std) * noise
        else:
            noise = np.zeros_like(mean)
            actions = mean
        logp = (-0.5 * noise**2 - log_std - 0.5 * LOG_2PI).sum(axis=-1, dtype=np.float32)
        dist_inputs = np.concatenate([mean, np.broadcast_to(log_std, mean.shape)], axis=-1)
        return actions.astype(np.float32), logp, dist_inputs
