"""The RPO pieces alone (no Ray cluster): normalisers, losses, module, episode keys, flags."""

from __future__ import annotations

import hashlib
import uuid

import numpy as np
import pytest
import torch

from tadpol.agents.normalize import ObsNormalizer, RewardNormalizer, RunningMeanStd
from tadpol.agents.relabel import episode_key
from tadpol.agents.rpo.config import CLEANRL, RPOPreset, preset
from tadpol.agents.rpo.learner import clipped_losses
from tadpol.errors import TadpolError


def test_running_mean_std_equals_the_moments_of_everything_seen():
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, (500, 4))
    rms = RunningMeanStd((4,), epsilon=1e-12)
    for chunk in np.array_split(data, 7):
        rms.update(chunk)
    np.testing.assert_allclose(rms.mean, data.mean(0), rtol=1e-9)
    np.testing.assert_allclose(rms.var, data.var(0), rtol=1e-9)


def test_obs_normalizer_normalises_clips_and_freezes():
    norm = ObsNormalizer((2,), clip=10.0)
    rng = np.random.default_rng(1)
    for _ in range(200):
        norm(rng.normal([5.0, -2.0], [3.0, 0.5], (1, 2)))
    state = norm.get_state()
    out = norm(np.array([[5.0, 1000.0]]), update=False)
    assert norm.get_state()["count"] == state["count"]  # frozen
    expected0 = (5.0 - state["mean"][0]) / np.sqrt(state["var"][0] + 1e-8)
    assert out[0, 0] == pytest.approx(expected0, rel=1e-5)
    assert out[0, 1] == 10.0  # clipped
    assert out.dtype == np.float32


def test_reward_normalizer_scales_by_the_running_return_std_by_hand():
    gamma = 0.9
    norm = RewardNormalizer(gamma, clip=10.0)
    rewards = [1.0, 2.0, 3.0]
    out = norm.normalize(rewards, terminated_at_end=False)
    # By hand: returns 1, 2.9, 5.61 merged one at a time into mean 0 / var 1 / count 1e-4.
    mean, var, count, g, expected = 0.0, 1.0, 1e-4, 0.0, []
    for r in rewards:
        g = g * gamma + r
        total = count + 1
        delta = g - mean
        mean += delta / total
        var = (var * count + delta**2 * count / total) / total
        count = total
        expected.append(r / np.sqrt(var + 1e-8))
    np.testing.assert_allclose(out, np.clip(expected, -10, 10), rtol=1e-6)
    assert out[0] == 10.0  # the first step's 1 / sqrt(~2e-4) is clipped
    # The return carries into the next chunk of the same env, and restarts after termination.
    assert norm.returns[0] == pytest.approx(5.61)
    norm.normalize([1.0], terminated_at_end=True)
    assert norm.returns[0] == 0.0


def test_clipped_losses_match_a_hand_computation():
    new_logp = torch.tensor([0.0, 0.5, -0.5, 0.1])
    old_logp = torch.zeros(4)
    adv = torch.tensor([1.0, -1.0, 2.0, 0.0])
    new_v = torch.tensor([1.0, 2.0, 0.0, 5.0])
    old_v = torch.tensor([0.5, 2.5, 0.0, 4.0])
    returns = torch.tensor([1.5, 1.0, 1.0, 4.0])
    clip = 0.2
    policy, value, _ = clipped_losses(new_logp, old_logp, adv, new_v, old_v, returns, clip)
    a = (adv - adv.mean()) / (adv.std() + 1e-8)
    ratio = new_logp.exp()
    expected_policy = torch.max(-a * ratio, -a * ratio.clamp(0.8, 1.2)).mean()
    v_clip = old_v + (new_v - old_v).clamp(-clip, clip)
    expected_value = 0.5 * torch.max((new_v - returns) ** 2, (v_clip - returns) ** 2).mean()
    assert float(policy) == pytest.approx(float(expected_policy), rel=1e-6)
    assert float(value) == pytest.approx(float(expected_value), rel=1e-6)
    # By hand, max(unclipped, clipped) per row: V_old + clip(V - V_old, +-0.2) is 0.7, 2.3, 0.0,
    # 4.2, so the rows give max(0.25, 0.64), max(1.0, 1.69), max(1, 1), max(1.0, 0.04).
    assert float(value) == pytest.approx(0.5 * (0.64 + 1.69 + 1.0 + 1.0) / 4, rel=1e-6)


def _module(alpha):
    import gymnasium as gym

    from tadpol.agents.rpo.module import RPOTorchModule

    return RPOTorchModule(observation_space=gym.spaces.Box(-np.inf, np.inf, (5,), np.float32),
                          action_space=gym.spaces.Box(-1, 1, (3,), np.float32),
                          model_config={"hidden": [64, 64], "rpo_alpha": alpha})


def test_module_is_cleanrl_shaped_and_act_logp_is_the_learners_logp():
    from ray.rllib.core.columns import Columns

    torch.manual_seed(0)
    module = _module(0.0)
    linears = [m for m in module.actor_mean if isinstance(m, torch.nn.Linear)]
    assert [tuple(layer.weight.shape) for layer in linears] == [(64, 5), (64, 64), (3, 64)]
    assert all(isinstance(m, (torch.nn.Linear, torch.nn.Tanh)) for m in module.actor_mean)
    # Orthogonal rows (gain sqrt 2), small actor output layer, separate critic.
    w = linears[0].weight.detach()
    np.testing.assert_allclose((w.T @ w).numpy(), 2.0 * np.eye(5), atol=1e-4)
    assert float(linears[-1].weight.detach().norm()) < 0.05
    assert module.critic[0].weight.data_ptr() != linears[0].weight.data_ptr()
    obs = np.random.default_rng(0).normal(size=(8, 5)).astype(np.float32)
    actions, logp, dist_inputs = module.act(obs, True, np.random.default_rng(1))
    dist = module.get_train_action_dist_cls().from_logits(
        module.forward_train({Columns.OBS: torch.from_numpy(obs)})[Columns.ACTION_DIST_INPUTS])
    np.testing.assert_allclose(dist.logp(torch.from_numpy(actions)).detach().numpy(), logp,
                               rtol=1e-5, atol=1e-5)
    mean, _, _ = module.act(obs, False, np.random.default_rng(1))
    np.testing.assert_allclose(mean, dist_inputs[:, :3], atol=1e-6)


def test_rpo_perturbs_the_mean_in_the_update_only_within_alpha():
    from ray.rllib.core.columns import Columns

    module = _module(0.5)
    obs = torch.randn(256, 5)
    clean = module.forward_inference({Columns.OBS: obs})[Columns.ACTION_DIST_INPUTS][:, :3]
    noisy = module.forward_train({Columns.OBS: obs})[Columns.ACTION_DIST_INPUTS][:, :3]
    shift = (noisy - clean).detach()
    assert float(shift.abs().max()) <= 0.5 and float(shift.abs().max()) > 0.4
    again = module.forward_inference({Columns.OBS: obs})[Columns.ACTION_DIST_INPUTS][:, :3]
    assert torch.equal(clean, again)
    assert preset("cleanrl", "ppo").rpo_alpha == 0.0 and preset("cleanrl", "rpo").rpo_alpha == 0.5


def test_cleanrl_preset_has_every_hyperparameter():
    assert CLEANRL.batch_size == 2048 and CLEANRL.batch_size // CLEANRL.minibatch_size == 32
    assert (CLEANRL.learning_rate, CLEANRL.adam_eps, CLEANRL.gamma, CLEANRL.gae_lambda) == (3e-4, 1e-5, 0.99, 0.95)
    assert (CLEANRL.update_epochs, CLEANRL.clip_coef, CLEANRL.entropy_coef, CLEANRL.vf_coef,
            CLEANRL.max_grad_norm) == (10, 0.2, 0.0, 0.5, 0.5)
    assert CLEANRL.normalize_observations and CLEANRL.normalize_rewards
    assert RPOPreset.from_dict(CLEANRL.to_dict()) == CLEANRL
    with pytest.raises(TadpolError):
        RPOPreset.from_dict({"learning_rat": 1.0})


# episode_key("6.0.1"), computed once.
PINNED_EPISODE_KEY = 8254117651362751905


def test_episode_key_is_the_documented_hash_of_the_id():
    # By hand: the id's SHA-256, its first 16 hex digits (8 bytes, big-endian) as a number,
    # modulo 2**63 (the top bit cleared).
    ids = ["a3f1", "6.0.1", "6.0e.1", "0.3.17", "", *(f"{i:032x}" for i in range(20))]
    for episode_id in ids:
        by_hand = int(hashlib.sha256(episode_id.encode()).hexdigest()[:16], 16) % 2**63
        assert episode_key(episode_id) == by_hand, episode_id
    # Some of these digests start with the top bit set, so the clearing is part of what is checked.
    assert any(hashlib.sha256(i.encode()).digest()[0] >= 0x80 for i in ids)
    # Pinned: a run resumed by a later version of the code must key its episodes' noise as before.
    assert episode_key("6.0.1") == PINNED_EPISODE_KEY


def test_episode_ids_of_many_runs_never_share_a_key():
    from types import SimpleNamespace

    from tadpol.agents.relabel import EpisodeIds

    ids = [uuid.UUID(int=i).hex for i in range(1000)]  # unseeded runs: RLlib-style uuids
    for seed in range(4):
        for worker in range(4):
            for evaluation in (False, True):
                runner = EpisodeIds(SimpleNamespace(seed=seed, in_evaluation=evaluation), worker)
                ids += [runner.next() for _ in range(500)]
    assert len(set(ids)) == len(ids) == 1000 + 4 * 4 * 2 * 500
    assert len({episode_key(i) for i in ids}) == len(ids)


def test_hp_flags_are_typed_from_the_dataclass():
    from tadpol.agents.commands import parse_hyperparameters
    from tadpol.agents.rpo.presets import CLEANRL

    assert parse_hyperparameters(["rpo_alpha=0.01", "num-envs=4", "anneal_lr=false",
                                  "hidden=32,32"], CLEANRL) == {
        "rpo_alpha": 0.01, "num_envs": 4, "anneal_lr": False, "hidden": (32, 32)}
    with pytest.raises(TadpolError, match="NAME=VALUE"):
        parse_hyperparameters(["alpha=0.1"], CLEANRL)
    with pytest.raises(TadpolError, match="takes a int"):
        parse_hyperparameters(["num_envs=two"], CLEANRL)
    # One parser for every agent: TD-MPC's fields, typed from its own preset (1e5 is a whole int).
    from tadpol.agents.tdmpc.config import TDMPC_V1

    assert parse_hyperparameters(["seed_steps=1e3", "horizon=3", "lr=0.001"], TDMPC_V1) == {
        "seed_steps": 1000, "horizon": 3, "lr": 0.001}
    with pytest.raises(TadpolError, match="NAME=VALUE with NAME one of"):
        parse_hyperparameters(["rpo_alpha=0.1"], TDMPC_V1)
    with pytest.raises(TadpolError, match="takes a int"):
        parse_hyperparameters(["horizon=2.5"], TDMPC_V1)
