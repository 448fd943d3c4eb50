"""TD-MPC's parts alone: the planner's math on fixed models, the sequence replay, the losses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tadpol.agents.tdmpc.planner import (
    PlannerSettings,
    estimate_value,
    linear_schedule,
    plan,
    policy_rollout,
    shift_mean,
)
from tadpol.agents.tdmpc.replay import SequenceReplay
from tadpol.agents.tdmpc.world_model import WorldModel


def planner_settings(**changes) -> PlannerSettings:
    """TD-MPC v1's planner with `changes`: the values a test does not set are the preset's."""
    import dataclasses

    from tadpol.agents.tdmpc.presets import TDMPC_V1

    return dataclasses.replace(TDMPC_V1.planner_settings(), **changes)


class QuadraticModel:
    """z' = z, r(z, a) = -|a - target|^2, Q = 0, and a policy prior that always says -target."""

    action_dim = 2

    def __init__(self, target):
        self.target = torch.as_tensor(target, dtype=torch.float32)

    def next(self, z, a):
        return z

    def reward(self, z, a):
        return -((a - self.target) ** 2).sum(-1)

    def pi(self, z, std=0.0, generator=None):
        return (-self.target).expand(*z.shape[:-1], 2)

    def Q(self, z, a):
        zero = torch.zeros(z.shape[:-1])
        return zero, zero


def test_estimate_value_is_the_discounted_return_plus_the_terminal_q():
    model = QuadraticModel([0.5, -0.5])
    z = torch.zeros(3, 4)
    actions = torch.zeros(2, 3, 2)  # h=2: reward -(0.25 + 0.25) per step
    value = estimate_value(model, z, actions, discount=0.9)
    assert torch.allclose(value, torch.full((3,), -0.5 - 0.9 * 0.5))


def test_planner_beats_the_policy_prior_on_a_fixed_model():
    settings = planner_settings(horizon=3, iterations=6, num_samples=256, num_elites=32,
                                num_pi_trajs=8, discount=0.99)
    target = [0.6, -0.3]
    model = QuadraticModel(target)
    z = torch.zeros(4, 5)
    g = torch.Generator().manual_seed(0)
    result = plan(model, z, settings, generator=g)
    assert result.action.shape == (4, 2) and result.mean.shape == (4, 3, 2)
    # The planned mean is near the optimum; the prior's sequence is far from it.
    assert torch.allclose(result.action, torch.tensor(target).expand(4, 2), atol=0.1)
    planned = estimate_value(model, z, result.mean.transpose(0, 1), settings.discount)
    prior = estimate_value(model, z, policy_rollout(model, z, 3), settings.discount)
    assert (planned > prior + 1.0).all(), (planned, prior)


def test_planner_improves_a_random_world_models_predicted_return():
    torch.manual_seed(0)
    wm = WorldModel(obs_dim=6, action_dim=3, latent_dim=8, mlp_dim=32, enc_dim=16)
    # Non-zero reward and Q heads (they start zero-initialised): a fixed, non-trivial model.
    for head in (wm.reward_head, wm.q1, wm.q2):
        torch.nn.init.normal_(head[-1].weight, std=0.5)
    settings = planner_settings(horizon=4, iterations=6, num_samples=256, num_elites=32,
                                num_pi_trajs=12, min_std=0.0)
    z = wm.encode(torch.randn(16, 6))
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        result = plan(wm, z, settings, generator=g)
        planned = estimate_value(wm, z, result.mean.transpose(0, 1), settings.discount)
        prior = estimate_value(wm, z, policy_rollout(wm, z, 4), settings.discount)
    assert (planned >= prior - 1e-4).float().mean() >= 0.9, (planned - prior)
    assert (planned - prior).mean() > 0.1


def test_planner_is_deterministic_given_a_seed_and_warm_starts_from_the_shifted_mean():
    model = QuadraticModel([0.2, 0.1])
    s = planner_settings(horizon=3, iterations=2, num_samples=64, num_elites=8, num_pi_trajs=4)
    z = torch.zeros(2, 3)
    a = plan(model, z, s, explore=True, generator=torch.Generator().manual_seed(5))
    b = plan(model, z, s, explore=True, generator=torch.Generator().manual_seed(5))
    assert torch.equal(a.action, b.action) and torch.equal(a.mean, b.mean)
    prev = torch.arange(2 * 3 * 2, dtype=torch.float32).reshape(2, 3, 2)
    shifted = shift_mean(prev)
    assert torch.equal(shifted[:, :2], prev[:, 1:]) and (shifted[:, 2] == 0).all()
    assert linear_schedule(0.5, 0.05, 100, 50) == pytest.approx(0.275)
    assert linear_schedule(0.5, 0.05, 100, 1000) == pytest.approx(0.05)


def _chunk(replay, eid, t0, n, obs_dim=2, terminated=False, done=False, base=0.0):
    obs = base + np.arange(t0, t0 + n + 1, dtype=np.float32)[:, None].repeat(obs_dim, 1)
    actions = np.arange(t0, t0 + n, dtype=np.float32)[:, None]
    rewards = np.arange(t0, t0 + n, dtype=np.float32)
    replay.add_chunk(eid, t0, obs, actions, rewards, terminated=terminated, done=done)


def test_replay_sequences_stay_inside_one_episode_and_follow_time():
    replay = SequenceReplay(capacity=64, obs_dim=2, action_dim=1, horizon=3, seed=0)
    _chunk(replay, "a", 0, 5)                 # windows starting at t = 0, 1, 2
    assert replay.num_starts == 3
    _chunk(replay, "b", 0, 4, done=True, terminated=True, base=100.0)
    _chunk(replay, "a", 5, 5, done=True)     # episode a continues, then ends (10 steps)
    assert replay.num_starts == (10 - 3 + 1) + (4 - 3 + 1)
    batch = replay.sample(500)
    obs, actions, rewards, done = batch["obs"], batch["actions"], batch["rewards"], batch["terminateds"]
    assert obs.shape == (500, 4, 2) and actions.shape == (500, 3, 1) and rewards.shape == (500, 3)
    # Consecutive steps of one episode: obs t, t+1, ...; action t pairs with obs t.
    assert np.all(np.diff(obs[:, :, 0], axis=1) == 1.0)
    assert np.all(obs[:, :3, 0] % 100 == actions[:, :, 0])
    in_b = obs[:, 0, 0] >= 100
    # Every window of episode a once, including those across its two chunks (t0 = 3, 4).
    assert set(obs[~in_b][:, 0, 0].astype(int)) == set(range(8))
    assert in_b.any() and (~in_b).any()
    # Episode b terminated after its 4th step: that transition (t=3) is flagged, nothing else.
    assert np.all(done[~in_b] == 0)
    assert np.all((done[in_b] == 1) == (actions[in_b][:, :, 0] == 3))


def test_replay_joins_one_step_chunks_into_windows():
    replay = SequenceReplay(capacity=100, obs_dim=2, action_dim=1, horizon=3, seed=0)
    for t in range(8):
        _chunk(replay, "a", t, 1, done=t == 7)
    batch = replay.sample(400)
    assert set(batch["obs"][:, 0, 0].astype(int)) == set(range(6))
    assert np.all(np.diff(batch["obs"][:, :, 0], axis=1) == 1.0)


def test_replay_overwrites_the_oldest_data_and_round_trips_its_state():
    replay = SequenceReplay(capacity=20, obs_dim=2, action_dim=1, horizon=2, seed=0)
    for k in range(5):  # 5 episodes of 6 steps (7 slots each) into 20 slots
        _chunk(replay, f"e{k}", 0, 6, done=True, base=100.0 * k)
    batch = replay.sample(300)
    episodes = set((batch["obs"][:, 0, 0] // 100).astype(int))
    assert episodes <= {2, 3, 4} and 4 in episodes
    assert np.all(np.diff(batch["obs"][:, :, 0], axis=1) == 1.0)
    copy = SequenceReplay(capacity=20, obs_dim=2, action_dim=1, horizon=2, seed=1)
    copy.set_state(replay.get_state())
    assert np.array_equal(copy.sample(50)["obs"], replay.sample(50)["obs"])


def test_losses_are_finite_and_the_policy_loss_leaves_q_alone():
    import gymnasium as gym
    from ray.rllib.core.columns import Columns

    from tadpol.agents.tdmpc.config import SMALL
    from tadpol.agents.tdmpc.learner import tdmpc_losses
    from tadpol.agents.tdmpc.module import TDMPCTorchRLModule

    module = TDMPCTorchRLModule(observation_space=gym.spaces.Box(-1, 1, (5,)),
                                action_space=gym.spaces.Box(-1, 1, (2,)),
                                model_config=SMALL.to_dict())
    for head in (module.world_model.q1, module.world_model.q2):  # zero-initialised at first
        torch.nn.init.normal_(head[-1].weight)
    B, H = 8, SMALL.horizon
    batch = {Columns.OBS: torch.randn(B, H + 1, 5), Columns.ACTIONS: torch.rand(B, H, 2) * 2 - 1,
             Columns.REWARDS: torch.randn(B, H), Columns.TERMINATEDS: torch.zeros(B, H)}
    terms = tdmpc_losses(module, batch, module._forward_train(batch))
    assert all(torch.isfinite(v) for v in terms.values())
    terms["policy_loss"].backward()
    wm = module.world_model
    assert all(p.grad is None or not p.grad.any() for p in wm.model_parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in wm.policy_parameters())


def test_a_budget_inside_the_seed_steps_is_named():
    from tadpol.agents.tdmpc.agent import seed_env_steps, seed_steps_problem
    from tadpol.agents.tdmpc.train import tdmpc_settings

    # small preset: 1000 seed agent steps; the dog repeats each action twice.
    dog = tdmpc_settings(env="dog-run", reward="gt", prompt=None, steps=2000, preset="small")
    assert seed_env_steps(dog) == 2000
    assert "2000 env steps are all TD-MPC seed steps" in seed_steps_problem(dog)
    assert seed_steps_problem(tdmpc_settings(env="dog-run", reward="gt", prompt=None, steps=2002,
                                             preset="small")) is None
    fewer = tdmpc_settings(env="dog-run", reward="gt", prompt=None, steps=2000, preset="small",
                           overrides={"seed_steps": 100})
    assert seed_env_steps(fewer) == 200 and seed_steps_problem(fewer) is None
