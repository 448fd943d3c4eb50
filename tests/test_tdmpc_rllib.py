"""TD-MPC on RLlib: it learns Pendulum swing-up from the env reward, checkpoints restore the same
actions, weights reach remote env runners, and a dog-run run with a text reward goes end to end.
One Ray session for the file."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import tadpol.envs  # noqa: F401  (GL backend first)
from tadpol.agents.tdmpc import TDMPCConfig, preset
from tadpol.agents.tdmpc.evaluate import rollout

pytestmark = pytest.mark.slow  # starts Ray, trains or runs the CLI end to end: `make test`, not `make check`

PENDULUM = "Pendulum-v1"


@pytest.fixture(scope="module", autouse=True)
def ray_session(local_ray):
    torch.set_num_threads(1)
    yield


def _config(hp, seed=0, env=PENDULUM, env_config=None):
    return (TDMPCConfig().environment(env, env_config=env_config or {}).framework("torch")
            .env_runners(num_env_runners=hp.num_env_runners, rollout_fragment_length=hp.rollout_steps)
            .training(**hp.to_dict()).debugging(seed=seed))


def _random_return(episodes=10, seed=100) -> float:
    env = gym.make(PENDULUM)
    rng = np.random.default_rng(0)
    returns = []
    for k in range(episodes):
        env.reset(seed=seed + k)
        total, done = 0.0, False
        while not done:
            _, r, terminated, truncated, _ = env.step(rng.uniform(-2, 2, size=1).astype(np.float32))
            total += r
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


# Pendulum swing-up on the small preset at half its width (latent 16, MLPs of 64, 32 planner
# samples: it swings up as early, each step ~20% cheaper), batch 64: 500 random seed steps, 250
# pretraining updates, then one update per agent step. A random policy scores about -1250.
# Measured over 3 evaluation episodes: -1107 at 1500 agent steps, -723 at 2000, then swung up:
# -210 at 2500, -170 at 3000 (the full-width small preset: -1198, -717, -329, -212). So it is
# evaluated every 500 steps from 2500 (each evaluation plans 600 steps) and stops at the first
# swung-up evaluation; 4000 steps at most.
LEARN_HP = dict(seed_steps=500, pretrain_updates=250, batch_size=64, std_steps=2000,
                rollout_steps=100, latent_dim=16, mlp_dim=64, enc_dim=64, num_samples=32, num_elites=6)
LEARN_STEPS = 4000
EVAL_FROM, EVAL_EVERY = 2500, 500


def test_tdmpc_learns_pendulum_swing_up_from_the_env_reward():
    random_return = _random_return()
    # Far above random: a swung-up, balanced pendulum scores about -150 (random ~ -1250); one
    # that has not swung up yet stays below it (-723 at 2000 steps, when it swings it only partly).
    swung_up = 0.4 * random_return
    algo = _config(preset("small").replace(**LEARN_HP)).build_algo()
    env = gym.make(PENDULUM)
    evals = []
    try:
        while algo.agent_steps < LEARN_STEPS and not (evals and evals[-1] > swung_up):
            algo.train()
            if algo.agent_steps >= EVAL_FROM and algo.agent_steps % EVAL_EVERY == 0:
                rows = rollout(algo.inference_module(), env, 3, seed=100)
                evals.append(float(np.mean([r["episode_return_gt"] for r in rows])))
    finally:
        algo.stop()
    print("random", random_return, "evals", evals)
    assert evals and evals[-1] > swung_up, (evals, random_return)


def _obs(n=4, dim=3, seed=0):
    return np.random.default_rng(seed).standard_normal((n, dim)).astype(np.float32)


def test_checkpoint_restore_gives_the_same_actions(tmp_path):
    # A tenth of an update per agent step: what is checked is the state a restore brings back
    # (weights, both Adam states, counters), which 30 gradient steps change as well as 210.
    hp = preset("small").replace(seed_steps=100, pretrain_updates=10, rollout_steps=100, updates_per_step=0.1)
    algo = _config(hp).build_algo()
    obs = _obs()
    try:
        for _ in range(3):
            algo.train()
        assert algo.learning_started and algo.gradient_steps > 10
        module = algo.learner_module()
        module.seed(7)
        before_plan, before_state = module.act(obs, explore=False)
        module.seed(7)
        before_explore, _ = module.act(obs, before_state, explore=True)
        before_prior = module.policy_action(torch.as_tensor(obs)).numpy()
        # The env runner's (inference-only) module got the learner's weights.
        runner_module = algo.inference_module()
        runner_module.seed(7)
        assert np.allclose(runner_module.act(obs)[0], before_plan, atol=1e-6)
        algo.save_to_path(str(tmp_path / "ckpt"))
        steps, grads = algo.agent_steps, algo.gradient_steps
        # Seeded episode ids (the text reward's noise is keyed by them), their count checkpointed.
        started = algo.env_runner._episode_ids.count
        assert started >= 2 and algo.env_runner._ongoing_episodes[0].id_ == f"0.0.{started}"
    finally:
        algo.stop()

    restored = _config(hp, seed=123).build_algo()  # other seed: fresh, different weights
    try:
        fresh = restored.learner_module()
        assert not np.allclose(fresh.policy_action(torch.as_tensor(obs)).numpy(), before_prior)
        restored.restore_from_path(str(tmp_path / "ckpt"))
        assert (restored.agent_steps, restored.gradient_steps) == (steps, grads)
        assert restored.env_runner._episode_ids.count == started
        module = restored.learner_module()
        assert np.allclose(module.policy_action(torch.as_tensor(obs)).numpy(), before_prior, atol=1e-6)
        module.seed(7)
        after_plan, after_state = module.act(obs, explore=False)
        module.seed(7)
        after_explore, _ = module.act(obs, after_state, explore=True)
        assert np.allclose(after_plan, before_plan, atol=1e-6)
        assert np.allclose(after_explore, before_explore, atol=1e-6)
        runner_module = restored.inference_module()
        runner_module.seed(7)
        assert np.allclose(runner_module.act(obs)[0], before_plan, atol=1e-6)
        assert float(runner_module.act_randomly) == 0.0
        restored.train()  # and it trains on from there (replay refills first)
    finally:
        restored.stop()


def test_remote_env_runners_act_with_the_synced_planner():
    hp = preset("small").replace(seed_steps=60, pretrain_updates=5, rollout_steps=60,
                                 num_env_runners=1)
    algo = _config(hp).build_algo()
    try:
        for _ in range(3):
            algo.train()
        assert algo.env_runner_group.num_remote_workers() == 1
        assert algo.agent_steps == 180 and algo.gradient_steps > 5
        learner_state = algo.learner_module().get_state(inference_only=True)
        remote = algo.env_runner_group.foreach_env_runner(
            lambda r: {k: v for k, v in r.module.get_state().items()}, local_env_runner=False)[0]
        for key, value in remote.items():
            assert np.allclose(value, learner_state[key]), key
        remote_ids = algo.env_runner_group.foreach_env_runner(
            lambda r: [e.id_ for e in r._ongoing_episodes], local_env_runner=False)[0]
        assert all(i.startswith("0.1.") for i in remote_ids)  # seed 0, env runner 1
        assert "world_model.target_encoder.0.weight" not in remote  # inference-only module
    finally:
        algo.stop()


def test_dog_run_with_a_stub_text_reward_end_to_end(tmp_path):
    from tadpol.agents.metrics import read_rows
    from tadpol.agents.tdmpc.train import tdmpc_settings, train_tdmpc
    from tadpol.rewards import RewardSpec, ShapingSpec

    spec = RewardSpec(family="stub", prompt="a dog walking", seed=0, profile="local")
    settings = tdmpc_settings(
        env="dog-run", reward="stub", prompt=spec.prompt, steps=240, seed=0, preset="small",
        overrides={"seed_steps": 60, "pretrain_updates": 4, "rollout_steps": 60,
                   "batch_size": 16, "num_samples": 16, "num_elites": 4, "iterations": 2},
        reward_spec=spec, shaping=ShapingSpec(velocity_weight=1.0),
        render={"size": 32}, env_options={"time_limit": 50}, use_service=False, eval_every=2,
        eval_episodes=1, checkpoint_every=2)
    replayed = []

    def check(algo, row):
        rewards = algo.replay.rewards[:len(algo.replay)]
        replayed.append(rewards[rewards != 0].copy())  # 0 only in segments' final-obs slots

    summary = train_tdmpc(settings, tmp_path / "run", progress=False, video_frames=20,
                          on_iteration=check)
    # The replay holds the relabelled rewards: stub score in (0, 1) plus the velocity bonus in
    # [0.2, 1] (the dog's own run reward under random actions is ~0.005 per step).
    assert len(replayed[-1]) >= 100 and replayed[-1].min() > 0.2 and replayed[-1].max() < 2.0
    assert summary["env_steps"] == 240 and summary["agent_steps"] == 120
    rows = read_rows(tmp_path / "run")
    train_rows = [r for r in rows if "charts/text_reward_per_step" in r]
    assert train_rows and all(r["charts/text_reward_per_step"] is not None for r in train_rows)
    assert any(r.get("charts/text_return_mean") is not None for r in train_rows)
    assert any(r.get("charts/gt_return_mean") is not None for r in train_rows)
    final = summary["final_eval"]
    for task in ("run", "walk", "stand"):
        assert final[f"eval/dog-{task}_return_mean"] is not None
    assert final["eval/gt_return_mean"] == pytest.approx(final["eval/dog-run_return_mean"], rel=1e-5)
    assert (tmp_path / "run" / "video.mp4").stat().st_size > 0
    assert (tmp_path / "run" / "checkpoints" / "latest").exists()
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["settings"]["agent"] == "tdmpc" and config["note"]


def test_reward_constant_reaches_the_learner_as_one_per_step_plus_shaping():
    # Survival alone on TD-MPC: the relabeller writes 1 + 0.5 * clip(|v_x|, 0.2, 1) per step,
    # nothing is rendered, and every reward the learner samples from the replay is one of them.
    from ray.rllib.callbacks.callbacks import RLlibCallback

    from tadpol.agents.metrics import SampleStats
    from tadpol.agents.relabel import relabel_callback_for
    from tadpol.agents.tdmpc.agent import build_tdmpc, tdmpc_row
    from tadpol.agents.tdmpc.train import tdmpc_settings
    from tadpol.rewards import ShapingSpec

    class Velocities(RLlibCallback):
        seen: list = []
        saw_frame = False

        def on_sample_end(self, *, samples, **kwargs):
            for episode in samples:
                infos = episode.get_infos()
                Velocities.seen += [infos[i]["x_velocity"] for i in range(1, len(episode) + 1)]
                Velocities.saw_frame |= any("frame" in info for info in infos)

    settings = tdmpc_settings(
        env="inverted-double-pendulum", reward="constant", prompt=None, steps=400, seed=1,
        preset="small", shaping=ShapingSpec(velocity_weight=0.5), use_service=False,
        overrides={"seed_steps": 100, "pretrain_updates": 2, "rollout_steps": 100, "batch_size": 16,
                   "num_samples": 16, "num_elites": 4, "iterations": 2})
    assert settings.spec is None and settings.env_options["render"] is False
    Velocities.seen, Velocities.saw_frame = [], False
    algo = build_tdmpc(settings, callbacks=[Velocities, relabel_callback_for(settings)])
    sampled = []
    replay_sample = algo.replay.sample
    algo.replay.sample = lambda n: sampled.append(replay_sample(n)) or sampled[-1]
    rows = []
    try:
        for _ in range(3):
            algo.train()
            rows.append(tdmpc_row(algo, {}, algo.drain_sample_stats() or SampleStats(), 1.0, relabelled=True))
    finally:
        algo.stop()
    by_hand = (1.0 + 0.5 * np.clip(np.abs(np.array(Velocities.seen)), 0.2, 1.0)).astype(np.float32)
    learner_rewards = np.concatenate([s["rewards"].ravel() for s in sampled])
    assert len(learner_rewards) > 0 and not Velocities.saw_frame
    assert np.isin(learner_rewards, by_hand).all(), learner_rewards[~np.isin(learner_rewards, by_hand)][:5]
    assert len(np.unique(learner_rewards)) > 10  # the velocity bonus varies: not one value over and over
    assert any(r.get("charts/gt_return_mean") is not None for r in rows)  # the ground truth still logged
