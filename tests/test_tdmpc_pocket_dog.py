"""TD-MPC from the dog's committed pocket model: a short CPU run goes end to end, and what its
learner trains on are the pocket model's scores of the frames the run rendered."""

from __future__ import annotations

import numpy as np
import pytest

import tadpol.envs  # noqa: F401  (GL backend first)

# isort: split
import torch
from ray.rllib.callbacks.callbacks import RLlibCallback

from tadpol.agents.relabel import episode_key
from tadpol.rewards import RewardSpec, build
from tadpol.rewards.pocket import model_for

PROMPT = "a dog standing on its hind legs"


class SampleRecorder(RLlibCallback):
    """Runs before the relabeller: keeps each sample() call's frames, episode keys and steps."""

    calls: list = []

    def on_sample_end(self, *, samples, env_runner=None, **kwargs):
        if env_runner is not None and getattr(env_runner.config, "in_evaluation", False):
            return
        frames, keys, steps = [], [], []
        for episode in samples:
            n = len(episode)
            if n == 0:
                continue
            infos = episode.get_infos()
            frames.append(np.stack([infos[i]["frame"] for i in range(1, n + 1)]).copy())
            keys.append(np.full(n, episode_key(episode.id_), np.int64))
            steps.append(episode.t_started + np.arange(n))
        SampleRecorder.calls.append((np.concatenate(frames), np.concatenate(keys), np.concatenate(steps)))


@pytest.mark.slow
def test_tdmpc_from_the_dog_pocket_reward_learns_on_the_pocket_scores(local_ray, tmp_path):
    from tadpol.agents.relabel import relabel_callback
    from tadpol.agents.tdmpc.agent import build_tdmpc
    from tadpol.agents.tdmpc.train import tdmpc_settings

    torch.set_num_threads(1)
    folder = model_for("dog-stand")
    assert folder is not None, "the committed dog pocket model is missing"
    spec = RewardSpec(family="tadpol", prompt=PROMPT, model=folder, contrastive=True, schedule="per-frame",
                      seed=0, device="cpu", profile="local")
    settings = tdmpc_settings(
        env="dog-stand", reward="tadpol", prompt=PROMPT, steps=200, seed=0, preset="small",
        overrides={"seed_steps": 40, "pretrain_updates": 2, "rollout_steps": 40,
                   "batch_size": 8, "num_samples": 8, "num_elites": 2, "iterations": 1},
        reward_spec=spec, render={"size": 32}, env_options={"time_limit": 30}, use_service=False)
    # The run renders what the model was trained on: its camera, at its resolution.
    assert settings.env_options["camera"] == "profile" and settings.env_options["size"] == 32
    SampleRecorder.calls = []
    algo = build_tdmpc(settings, callbacks=[SampleRecorder, relabel_callback(spec, None, use_service=False)])
    try:
        for _ in range(3):
            algo.train()
        replay = algo.replay
        learned = replay.rewards[:len(replay)]
    finally:
        algo.stop()
    # Scored as the relabeller sends them: one request per sample() call (a pair model pairs a
    # frame with an earlier one from the same request).
    reference = build(spec)
    scores = np.concatenate([reference.score(*call) for call in SampleRecorder.calls]).astype(np.float32)
    assert len(scores) >= 100 and np.unique(scores).size > len(scores) // 2  # scores differ frame to frame
    stored = learned[learned != 0]  # 0 only in segments' final-observation slots
    assert len(stored) >= 50
    assert np.isin(stored, scores).all()  # every reward the learner sees is a pocket score of a frame
