"""Training on RLlib: RPO learns from the env reward, text rewards reach the learner exactly,
the non-text rewards pay what they say, the train/video commands run end to end, and a damaged
checkpoint is refused. That two runs of one seed are one run, and what a resume restores:
tests/test_reproducible_runs.py. One Ray session."""

from __future__ import annotations

import json

import numpy as np
import pytest

import tadpol.envs  # noqa: F401  (GL backend first)

# isort: split
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.core.columns import Columns

from tadpol.agents.relabel import episode_key, relabel_callback, relabel_callback_for
from tadpol.agents.rpo.agent import build_algorithm
from tadpol.agents.rpo.agent import evaluate as evaluate_policy
from tadpol.agents.train import RunSettings, latest_checkpoint, train
from tadpol.errors import TadpolError
from tadpol.rewards import RewardSpec, ShapingSpec, build
from tadpol.rewards.shaping import EpisodeHistory

IDP = "inverted-double-pendulum"


pytestmark = [pytest.mark.usefixtures("local_ray"), pytest.mark.slow]  # the local Ray (conftest)


class UntrainedEvaluation(RLlibCallback):
    """Evaluates the policy as built, before its first update: the same network init and the
    same evaluation episodes (seeds) as the run's own evaluations."""

    settings: RunSettings | None = None
    eval_return: float | None = None

    def on_algorithm_init(self, *, algorithm, **kwargs):
        row = evaluate_policy(algorithm, UntrainedEvaluation.settings)
        UntrainedEvaluation.eval_return = row["eval/gt_return_mean"]


def test_rpo_learns_to_balance_from_the_env_reward(tmp_path):
    # The baseline is the untrained deterministic policy, not a random one: its near-zero actions
    # already hold the pendulum up for ~80 return (uniform random actions: ~52 over 20 episodes).
    # Measured here (4 seeds, 15,360 steps, CleanRL's RPO with 512-step rollouts): untrained 80-82,
    # final evaluation 220-325 (2.7-4x), the mean training return of the last 10 iterations
    # 2.8-3.1x that of the first 5; 10,240 steps gave only 1.5-2.4x at the end.
    settings = RunSettings.create(
        env=IDP, reward="gt", prompt=None, steps=15_360, seed=3, agent="rpo",
        overrides={"rollout_steps": 512}, eval_every=10, eval_episodes=5, checkpoint_every=0)
    UntrainedEvaluation.settings, UntrainedEvaluation.eval_return = settings, None
    rows = []
    summary = train(settings, tmp_path / "run", progress=False,
                    callbacks=[UntrainedEvaluation, relabel_callback_for(settings)],
                    on_iteration=lambda algo, row: rows.append(row))
    untrained = UntrainedEvaluation.eval_return
    final = summary["final_eval"]["eval/gt_return_mean"]
    assert untrained is not None and final >= 2.0 * untrained, (final, untrained)
    curve = [r["charts/gt_return_mean"] for r in rows]
    assert len(curve) == 30 and None not in curve[:5]
    late = [r for r in curve[-10:] if r is not None]  # an iteration may end no episode
    assert np.mean(late) >= 2.0 * np.mean(curve[:5]), curve
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert rows[0]["charts/gt_return_mean"] is not None and "charts/env_steps_per_s" in rows[0]
    assert "charts/text_return_mean" not in rows[0] and "note" not in rows[0]
    assert (tmp_path / "run" / "tb").is_dir()


class FrameRecorder(RLlibCallback):
    """Runs before the relabeller: keeps a copy of every chunk's frames and keys."""

    chunks: list = []

    def on_sample_end(self, *, samples, **kwargs):
        for episode in samples:
            infos = episode.get_infos()
            n = len(episode)
            FrameRecorder.chunks.append({
                "id": episode.id_, "t0": episode.t_started, "done": episode.is_done,
                "frames": np.stack([infos[i]["frame"] for i in range(1, n + 1)]).copy(),
                "velocity": np.array([infos[i]["x_velocity"] for i in range(1, n + 1)]),
                "gt": np.array([infos[i]["gt_reward"] for i in range(1, n + 1)]),
            })


def test_learner_batch_rewards_are_the_service_scores_plus_shaping(tmp_path):
    spec = RewardSpec(family="stub", prompt="a pendulum standing upright", seed=5, profile="local")
    shaping = ShapingSpec(c1=0.3, c2=2.0, velocity_weight=0.5)
    settings = RunSettings.create(
        env=IDP, reward="stub", prompt=spec.prompt, steps=10_000, seed=2, reward_spec=spec,
        shaping=shaping, render={"size": 32},
        overrides={"rollout_steps": 200, "update_epochs": 1, "normalize_rewards": False})
    FrameRecorder.chunks = []
    algo = build_algorithm(settings, keep_last_batch=True,
                           callbacks=[FrameRecorder, relabel_callback(spec, shaping, use_service=True)])
    try:
        reference = build(spec)
        history: dict[str, EpisodeHistory] = {}
        continued = 0
        for _ in range(3):  # 200-step chunks: IDP episodes end and continue across calls
            start = len(FrameRecorder.chunks)
            algo.train()
            sampled = FrameRecorder.chunks[start:]
            # Scored as the relabeller sends them: one request holding every chunk of the
            # sample() call. (The stub's matrix-vector product rounds a row by where it sits in
            # the request, so chunk by chunk would differ in the last bit.)
            scores = reference.score(
                np.concatenate([c["frames"] for c in sampled]),
                np.concatenate([np.full(len(c["frames"]), episode_key(c["id"])) for c in sampled]),
                np.concatenate([c["t0"] + np.arange(len(c["frames"])) for c in sampled]))
            offsets = np.cumsum([0] + [len(c["frames"]) for c in sampled])
            expected, gt = [], []
            for chunk, a, b in zip(sampled, offsets[:-1], offsets[1:]):
                continued += chunk["id"] in history
                shaped, h = shaping.apply(scores[a:b], chunk["velocity"],
                                          history.pop(chunk["id"], EpisodeHistory()))
                if not chunk["done"]:
                    history[chunk["id"]] = h
                expected.append(shaped)
                gt.append(chunk["gt"])
            batch = algo.learner_group._learner.last_batch
            np.testing.assert_array_equal(batch[Columns.REWARDS], np.concatenate(expected))
            assert not np.allclose(batch[Columns.REWARDS], np.concatenate(gt))
        assert continued >= 1  # the shaping history was carried across sample() calls
        # Frames are gone from every episode the runner still holds.
        runner = algo.env_runner
        for chunks in runner._ongoing_episodes_for_metrics.values():
            for episode in chunks:
                assert all("frame" not in info for info in episode.get_infos())
        stats = runner._callbacks[-1].stats
        assert stats.score_calls == 3 and stats.frames_scored == 600  # one call per sample()
    finally:
        algo.stop()


class VelocityRecorder(RLlibCallback):
    """Runs before the relabeller: keeps every step's x velocity, and whether any frame was rendered."""

    velocities: list = []
    saw_frame: bool = False

    def on_sample_end(self, *, samples, **kwargs):
        for episode in samples:
            infos = episode.get_infos()
            VelocityRecorder.velocities.append(np.array([infos[i]["x_velocity"] for i in range(1, len(episode) + 1)]))
            VelocityRecorder.saw_frame |= any("frame" in info for info in infos)


def test_reward_none_trains_on_the_velocity_bonus_alone():
    # Paper B.4's baseline: the learner sees clip(|v_x|, 0.2, 1.0) per step and nothing else.
    shaping = ShapingSpec(velocity_weight=1.0)
    settings = RunSettings.create(
        env=IDP, reward="none", prompt="ignored", steps=10_000, seed=3, shaping=shaping,
        render={"size": 32}, overrides={"rollout_steps": 200, "update_epochs": 1, "normalize_rewards": False})
    assert settings.spec is None and settings.prompt is None and settings.env_options["render"] is False
    VelocityRecorder.velocities, VelocityRecorder.saw_frame = [], False
    algo = build_algorithm(settings, keep_last_batch=True,
                           callbacks=[VelocityRecorder, relabel_callback(None, shaping, fixed_score=0.0)])
    try:
        algo.train()
        v = np.concatenate(VelocityRecorder.velocities)
        by_hand = np.minimum(np.maximum(np.abs(v), 0.2), 1.0)
        # Exactly: clipping rounds nothing, so the learner's float32 is the float32 of the by-hand value.
        np.testing.assert_array_equal(algo.learner_group._learner.last_batch[Columns.REWARDS],
                                      by_hand.astype(np.float32))
        assert not VelocityRecorder.saw_frame and by_hand.std() > 0
    finally:
        algo.stop()
    with pytest.raises(TadpolError, match="velocity bonus alone"):
        RunSettings.create(env=IDP, reward="none", prompt=None, steps=100)


def test_reward_constant_pays_one_per_step_plus_shaping_and_logs_the_ground_truth():
    # Survival alone: 1 per step, nothing scored or rendered, the velocity bonus on top.
    shaping = ShapingSpec(velocity_weight=0.5)
    settings = RunSettings.create(
        env=IDP, reward="constant", prompt=None, steps=10_000, seed=3, shaping=shaping,
        render={"size": 32}, overrides={"rollout_steps": 200, "update_epochs": 1, "normalize_rewards": False})
    assert settings.spec is None and settings.env_options["render"] is False and settings.relabels
    VelocityRecorder.velocities, VelocityRecorder.saw_frame = [], False
    algo = build_algorithm(settings, keep_last_batch=True,
                           callbacks=[VelocityRecorder, relabel_callback_for(settings)])
    try:
        algo.train()
        v = np.concatenate(VelocityRecorder.velocities)
        by_hand = 1.0 + 0.5 * np.minimum(np.maximum(np.abs(v), 0.2), 1.0)
        np.testing.assert_array_equal(algo.learner_group._learner.last_batch[Columns.REWARDS],
                                      by_hand.astype(np.float32))
        assert not VelocityRecorder.saw_frame
    finally:
        algo.stop()
    with pytest.raises(TadpolError, match="the 'constant' reward scores every step alike.*--variance-c1"):
        RunSettings.create(env=IDP, reward="constant", prompt=None, steps=100, shaping=ShapingSpec(c1=0.5))


def test_reward_constant_run_logs_ground_truth_and_text_returns(tmp_path):
    settings = RunSettings.create(
        env=IDP, reward="constant", prompt=None, steps=400, seed=2, eval_every=0, eval_episodes=1,
        checkpoint_every=0, overrides={"rollout_steps": 200, "update_epochs": 1})
    rows = []
    train(settings, tmp_path / "run", progress=False, on_iteration=lambda algo, row: rows.append(row))
    # Without shaping an episode's text return is its length: 1 per step.
    done = [r for r in rows if r.get("charts/gt_return_mean") is not None]
    assert done and all(r["charts/text_return_mean"] == r["charts/episode_length_mean"] for r in done)
    assert all(0 < r["charts/gt_return_mean"] for r in done)
    assert all(r["charts/text_reward_per_step"] == 1.0 for r in rows)


def test_train_and_video_commands_end_to_end(tmp_path, capsys):
    from tadpol.cli import main

    run = tmp_path / "stub-run"
    code = main(["train", "--env", IDP, "--prompt", "a pendulum", "--reward", "stub", "--steps",
                 "300", "--seed", "1", "--out", str(run), "--hp", "rollout_steps=150",
                 "--hp", "update_epochs=1", "--eval-episodes", "1", "--size", "32", "--no-progress"])
    assert code == 0, capsys.readouterr().err
    config = json.loads((run / "config.json").read_text())
    assert config["note"] == "stub/tiny models: tests the pipeline, not the paper"
    assert config["settings"]["hyperparameters"]["rollout_steps"] == 150
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert all(r["note"] == config["note"] for r in rows)
    assert any("charts/text_return_mean" in r and "charts/gt_return_mean" in r for r in rows)
    assert latest_checkpoint(run) is not None
    # The second time, the folder holds a run: refused, nothing changed.
    before = (run / "metrics.jsonl").read_bytes()
    assert main(["train", "--env", IDP, "--prompt", "a pendulum", "--reward", "stub", "--steps",
                 "300", "--out", str(run)]) == 2
    assert "holds another run" in capsys.readouterr().err
    assert (run / "metrics.jsonl").read_bytes() == before

    video = tmp_path / "policy.mp4"
    assert main(["video", str(run), "--out", str(video), "--steps", "40", "--with-reward"]) == 0
    import imageio.v2 as imageio

    frames = imageio.mimread(video, memtest=False)
    assert len(frames) == 40 and frames[0].shape[0] == 32 + 18  # caption strip under the frame
    assert frames[5][:32].std() > 1.0  # not blank

    # The same policy scored by `tadpol score --policy`: deterministic, so twice the same csv.
    import pandas as pd

    outs = []
    for name in ("a.csv", "b.csv"):
        out = tmp_path / name
        assert main(["score", "--reward", "stub", "--prompt", "a pendulum", "--policy", str(run),
                     "--steps", "25", "--size", "32", "--out", str(out)]) == 0
        outs.append(pd.read_csv(out))
    pd.testing.assert_frame_equal(outs[0], outs[1], check_exact=True)
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert len(outs[0]) == 25 and "the policy of" in json.loads((tmp_path / "a.json").read_text())["source"]


def test_resuming_from_a_damaged_checkpoint_is_one_line_and_touches_nothing(tmp_path, capsys):
    from tadpol.cli import main

    run = tmp_path / "run"
    argv = ["train", "--env", IDP, "--reward", "gt", "--seed", "4", "--out", str(run),
            "--eval-every", "0", "--eval-episodes", "1", "--checkpoint-every", "1",
            "--hp", "rollout_steps=256", "--hp", "update_epochs=2", "--no-progress"]
    assert main(argv + ["--steps", "256"]) == 0
    capsys.readouterr()
    checkpoint = latest_checkpoint(run)
    # Bytes that are no pickle: what a disk error or a half-copied folder leaves.
    (checkpoint / "env_runner" / "state.pkl").write_bytes(b"\x80\xfe\xff garbage")
    before = {p.relative_to(run): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()}
    assert main(argv + ["--steps", "512", "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert f"checkpoint {checkpoint} is unreadable" in err and "fresh --out" in err, err
    after = {p.relative_to(run): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()}
    assert after == before
