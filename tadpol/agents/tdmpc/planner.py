"""TD-MPC's planner: MPPI-style sampling in latent space, pure torch, batched over envs.

For each env's latent z_0 (a batch of B), `plan` searches action sequences a_0..a_{h-1}:

    G(a) = sum_t gamma^t R(z_t, a_t) + gamma^h min(Q1, Q2)(z_h, pi(z_h))      z_{t+1} = d(z_t, a_t)

    repeat `iterations` times:
        N sequences ~ clamp(N(mean, std^2), -1, 1)  plus  P sequences rolled out by the policy prior
        elites   = the K sequences with the highest G
        weights  = softmax(temperature * G_elite)
        mean     <- momentum * mean + (1 - momentum) * sum_k w_k a_k
        std      <- clamp(sqrt(sum_k w_k (a_k - mean')^2), std_floor, max_std)

The first mean is the previous step's final mean shifted by one step (warm start; zeros for a
new episode), the first std is `max_std`. Exploring: the first action of one elite drawn with
probability w_k, plus N(0, std_0^2) noise (TD-MPC v1). Not exploring: the first action of the
final mean, deterministic given the generator's seed.

`model` is anything with `next(z, a)`, `reward(z, a)`, `pi(z, std, generator)` and
`Q(z, a) -> (q1, q2)` (tadpol.agents.tdmpc.world_model.WorldModel, or a hand-made one in tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class PlannerSettings:
    """What the planner reads of a TD-MPC preset: built by TDMPCPreset.planner_settings(), so every
    value has its one default there."""

    horizon: int
    """planning horizon h (steps rolled out in the latent model)"""
    iterations: int
    """refinement iterations per agent step"""
    num_samples: int
    """Gaussian action sequences per iteration"""
    num_elites: int
    """sequences the mean and std are refitted to"""
    num_pi_trajs: int
    """policy-prior sequences added to the candidates (TD-MPC: 5% of num_samples)"""
    temperature: float
    """elite weights exp(temperature * (G - max G))"""
    momentum: float
    """weight of the old mean in the mean update"""
    min_std: float
    """noise of the policy prior's actions inside the planner"""
    max_std: float
    """std of the first iteration, and the std's upper clamp"""
    discount: float
    """gamma of the returns the planner estimates"""


@dataclass
class PlanResult:
    action: torch.Tensor   # (B, A): the action to take
    mean: torch.Tensor     # (B, h, A): the final mean (the next step's warm start)
    std: torch.Tensor      # (B, h, A): the final std
    value: torch.Tensor    # (B,): the best elite's estimated return


def estimate_value(model, z: torch.Tensor, actions: torch.Tensor, discount: float,
                   policy_std: float = 0.0, generator: torch.Generator | None = None) -> torch.Tensor:
    """G for action sequences `actions` (h, ..., A) from latents `z` (..., L): the model's
    discounted rewards, then min(Q1, Q2) at z_h with the policy prior's action."""
    total = torch.zeros(z.shape[:-1], device=z.device, dtype=z.dtype)
    weight = 1.0
    for a in actions:
        total = total + weight * model.reward(z, a)
        z = model.next(z, a)
        weight *= discount
    q1, q2 = model.Q(z, model.pi(z, policy_std, generator))
    return total + weight * torch.min(q1, q2)


def policy_rollout(model, z: torch.Tensor, horizon: int, std: float = 0.0,
                   generator: torch.Generator | None = None) -> torch.Tensor:
    """The policy prior's action sequence from `z` (..., L) in the latent model: (h, ..., A)."""
    actions = []
    for t in range(horizon):
        a = model.pi(z, std, generator)
        actions.append(a)
        if t < horizon - 1:
            z = model.next(z, a)
    return torch.stack(actions)


def shift_mean(prev_mean: torch.Tensor) -> torch.Tensor:
    """Warm start: the previous mean (B, H, A) advanced one step, zeros appended."""
    return torch.cat([prev_mean[:, 1:], torch.zeros_like(prev_mean[:, :1])], dim=1)


@torch.no_grad()
def plan(model, z: torch.Tensor, settings: PlannerSettings, *, horizon: int | None = None,
         init_mean: torch.Tensor | None = None, std_floor: float | None = None,
         explore: bool = False, generator: torch.Generator | None = None) -> PlanResult:
    """Plan from latents `z` (B, L) (module docstring). `init_mean` (B, >=h, A) is the first
    mean (already shifted: see `shift_mean`); `std_floor` the scheduled lower clamp of the
    std (default `settings.min_std`)."""
    s = settings
    h = int(horizon or s.horizon)
    B, L = z.shape
    floor = s.min_std if std_floor is None else float(std_floor)
    n, p = s.num_samples, s.num_pi_trajs
    k = min(s.num_elites, n + p)
    A = model.action_dim
    device, dtype = z.device, z.dtype

    z_all = z[:, None, :].expand(B, n + p, L)
    pi_actions = None
    if p > 0:
        pi_actions = policy_rollout(model, z[:, None, :].expand(B, p, L), h, s.min_std, generator)
    if init_mean is None:
        mean = torch.zeros(h, B, A, device=device, dtype=dtype)
    else:
        mean = init_mean[:, :h].transpose(0, 1).to(dtype).clone()
    std = torch.full((h, B, A), s.max_std, device=device, dtype=dtype)

    for _ in range(s.iterations):
        eps = torch.randn((h, B, n, A), generator=generator, device=device, dtype=dtype)
        actions = (mean[:, :, None] + std[:, :, None] * eps).clamp(-1.0, 1.0)
        if pi_actions is not None:
            actions = torch.cat([actions, pi_actions], dim=2)
        value = estimate_value(model, z_all, actions, s.discount, s.min_std, generator)
        value = torch.nan_to_num(value, nan=0.0)
        elite_value, elite_index = value.topk(k, dim=1)                      # (B, k)
        elite_actions = actions.gather(2, elite_index[None, :, :, None].expand(h, B, k, A))
        score = torch.exp(s.temperature * (elite_value - elite_value.max(1, keepdim=True).values))
        score = score / score.sum(1, keepdim=True)
        w = score[None, :, :, None]
        new_mean = (w * elite_actions).sum(2)                                 # (h, B, A)
        new_std = ((w * (elite_actions - new_mean[:, :, None]) ** 2).sum(2)).sqrt()
        mean = s.momentum * mean + (1.0 - s.momentum) * new_mean
        std = new_std.clamp(floor, s.max_std)

    if explore:
        pick = torch.multinomial(score, 1, generator=generator)              # (B, 1)
        first = elite_actions[0].gather(1, pick[:, :, None].expand(B, 1, A))[:, 0]
        noise = torch.randn((B, A), generator=generator, device=device, dtype=dtype)
        action = (first + std[0] * noise).clamp(-1.0, 1.0)
    else:
        action = mean[0].clamp(-1.0, 1.0)
    return PlanResult(action=action, mean=mean.transpose(0, 1).contiguous(),
                      std=std.transpose(0, 1).contiguous(), value=elite_value[:, 0])


def linear_schedule(start: float, end: float, duration: int, step: int) -> float:
    """start -> end linearly over `duration` steps, then end."""
    if duration <= 0:
        return end
    mix = min(max(step / duration, 0.0), 1.0)
    return start + mix * (end - start)
