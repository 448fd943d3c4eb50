"""TD-MPC's task-oriented latent dynamics model (TOLD), its parts named as in the paper.

    z      = encode(s)                 encoder h_theta: state -> latent
    z'     = next(z, a)                latent dynamics d_theta
    r      = reward(z, a)              reward head R_theta
    a      = pi(z, std)                deterministic tanh policy prior pi_theta (+ clipped noise)
    q1, q2 = Q(z, a)                   twin action-value heads (first layer LayerNorm + tanh)

plus slow EMA copies of the encoder and the Q heads (`target_encode`, `target_Q`; built only
when `targets=True`: env runners' inference-only modules do without them). Architecture of
TD-MPC v1: ELU MLPs, orthogonal initialisation, zero-initialised last layers of the reward and
Q heads (so a fresh model predicts 0 reward and 0 value).
"""

from __future__ import annotations

import copy

import torch
from torch import nn

POLICY_NOISE_CLIP = 0.3
"""Policy-prior noise is a clipped Gaussian: a = clamp(mu + clamp(std * eps, +-0.3), -1, 1)."""


def mlp(sizes: list[int], first_norm: bool = False) -> nn.Sequential:
    """Linear layers with ELU between them; `first_norm` makes the first activation
    LayerNorm + tanh (TD-MPC's Q heads)."""
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(n_in, n_out))
        if i < len(sizes) - 2:
            if i == 0 and first_norm:
                layers += [nn.LayerNorm(n_out), nn.Tanh()]
            else:
                layers.append(nn.ELU())
    return nn.Sequential(*layers)


def _orthogonal_init(module: nn.Module) -> None:
    if isinstance(module, nn.Linear):
        nn.init.orthogonal_(module.weight)
        nn.init.zeros_(module.bias)


def _zero_last(seq: nn.Sequential) -> None:
    last = [m for m in seq if isinstance(m, nn.Linear)][-1]
    nn.init.zeros_(last.weight)
    nn.init.zeros_(last.bias)


class WorldModel(nn.Module):
    """encode / next / reward / pi / Q, and the EMA targets (module docstring)."""

    def __init__(self, obs_dim: int, action_dim: int, latent_dim: int = 50, mlp_dim: int = 512,
                 enc_dim: int = 256, targets: bool = True):
        super().__init__()
        self.obs_dim, self.action_dim, self.latent_dim = obs_dim, action_dim, latent_dim
        za = latent_dim + action_dim
        self.encoder = mlp([obs_dim, enc_dim, latent_dim])
        self.dynamics = mlp([za, mlp_dim, mlp_dim, latent_dim])
        self.reward_head = mlp([za, mlp_dim, mlp_dim, 1])
        self.policy = mlp([latent_dim, mlp_dim, mlp_dim, action_dim])
        self.q1 = mlp([za, mlp_dim, mlp_dim, 1], first_norm=True)
        self.q2 = mlp([za, mlp_dim, mlp_dim, 1], first_norm=True)
        self.apply(_orthogonal_init)
        for head in (self.reward_head, self.q1, self.q2):
            _zero_last(head)
        if targets:
            self.target_encoder = copy.deepcopy(self.encoder).requires_grad_(False)
            self.target_q1 = copy.deepcopy(self.q1).requires_grad_(False)
            self.target_q2 = copy.deepcopy(self.q2).requires_grad_(False)

    # --- the model's parts ---------------------------------------------------------------------

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return self.encoder(obs)

    def next(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.dynamics(torch.cat([z, a], dim=-1))

    def reward(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.reward_head(torch.cat([z, a], dim=-1)).squeeze(-1)

    def pi(self, z: torch.Tensor, std: float = 0.0,
           generator: torch.Generator | None = None) -> torch.Tensor:
        mu = torch.tanh(self.policy(z))
        if std <= 0:
            return mu
        eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        noise = (eps * std).clamp(-POLICY_NOISE_CLIP, POLICY_NOISE_CLIP)
        return (mu + noise).clamp(-1.0, 1.0)

    def Q(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        za = torch.cat([z, a], dim=-1)
        return self.q1(za).squeeze(-1), self.q2(za).squeeze(-1)

    # --- targets -------------------------------------------------------------------------------

    @property
    def has_targets(self) -> bool:
        return hasattr(self, "target_encoder")

    def target_encode(self, obs: torch.Tensor) -> torch.Tensor:
        return self.target_encoder(obs)

    def target_Q(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        za = torch.cat([z, a], dim=-1)
        return self.target_q1(za).squeeze(-1), self.target_q2(za).squeeze(-1)

    @torch.no_grad()
    def update_targets(self, tau: float) -> None:
        """Polyak averaging: target <- (1 - tau) * target + tau * online."""
        for online, target in ((self.encoder, self.target_encoder), (self.q1, self.target_q1),
                               (self.q2, self.target_q2)):
            for p, tp in zip(online.parameters(), target.parameters()):
                tp.lerp_(p, tau)

    # --- parameter groups (the learner's two optimisers) -------------------------------------

    def model_parameters(self) -> list[nn.Parameter]:
        """Encoder, dynamics, reward and Q heads: trained by the model loss."""
        return [p for m in (self.encoder, self.dynamics, self.reward_head, self.q1, self.q2)
                for p in m.parameters()]

    def policy_parameters(self) -> list[nn.Parameter]:
        return list(self.policy.parameters())

    def Q_frozen(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Q with its weights detached: gradients reach `a` (and through it pi) only."""
        from torch.func import functional_call

        za = torch.cat([z, a], dim=-1)
        out = []
        for head in (self.q1, self.q2):
            params = {k: v.detach() for k, v in head.named_parameters()}
            out.append(functional_call(head, params, (za,)).squeeze(-1))
        return out[0], out[1]
