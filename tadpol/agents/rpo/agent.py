"""The `rpo` and `ppo` agents (tadpol.agents.base.Agent): RPO on RLlib, and PPO as RPO with alpha 0.

The run's Algorithm is RLlib's PPO with the RPO module, CleanRL's learner and the lean local env
runner (config.py); its rewards are relabelled in that env runner (tadpol.agents.relabel), whose
statistics each iteration's row drains; evaluation is the env runner's deterministic episodes.
"""

from __future__ import annotations

from pathlib import Path

from tadpol.agents.base import Agent, SpeedBenchmark
from tadpol.agents.rpo.presets import PRESETS
from tadpol.agents.rpo.presets import preset as rpo_preset

# The evaluation episodes' seeds start here (past any training episode's).
EVAL_SEED_OFFSET = 1_000_000


def build_algorithm(settings, keep_last_batch: bool = False, callbacks=None):
    """The RLlib Algorithm for `settings` (Ray must be up). `callbacks` replaces the relabeller
    (a list whose last item should be the relabel_callback; tests put recorders before it);
    `keep_last_batch` keeps the learner's last batch for inspection (tests)."""
    import tadpol.envs as tenvs
    from tadpol.agents.relabel import relabel_callback_for
    from tadpol.agents.rpo.config import rpo_config

    tenvs.register_rllib()
    relabel = relabel_callback_for(settings)
    config = rpo_config(f"tadpol/{settings.env}", settings.env_options, settings.hp,
                        total_steps=settings.steps, seed=settings.seed,
                        callbacks=callbacks if callbacks is not None else relabel,
                        keep_last_batch=keep_last_batch)
    return config.build_algo()


def env_steps_of(algo) -> int:
    return int(algo.env_runner.num_env_steps_sampled_lifetime)


def evaluate(algo, settings, episodes: int | None = None) -> dict:
    """The local env runner's deterministic episodes on the ground-truth reward, summarised."""
    from tadpol.agents.metrics import episode_summary

    played = algo.env_runner.evaluate(episodes or settings.eval_episodes or 1,
                                      seed=settings.seed + EVAL_SEED_OFFSET)
    row = episode_summary(played, prefix="eval/")
    row["eval/env_steps"] = env_steps_of(algo)
    return row


def iteration_row(algo, result: dict, seconds: float, settings) -> dict:
    """tadpol.agents.metrics.iteration_row of the iteration: the relabeller's sample statistics
    (drained, so each row counts its own iteration) and the learner's losses."""
    from tadpol.agents.metrics import SampleStats
    from tadpol.agents.metrics import iteration_row as row_of
    from tadpol.agents.relabel import relabeler_of

    relabeler = relabeler_of(algo.env_runner)
    stats = relabeler.stats.drain() if relabeler is not None else SampleStats()
    learner = result.get("learners", {}).get("default_policy", {})
    return row_of(algo.iteration, env_steps_of(algo), seconds, stats, learner,
                  relabelled=settings.relabels)


class RPOAgent(Agent):
    """RPO (`rpo`: the preset's alpha, CleanRL's 0.5) or PPO (`ppo`: alpha 0)."""

    default_preset = "cleanrl"
    draws_rewards = True

    def __init__(self, name: str, label: str, description: str):
        self.name, self.label, self.description = name, label, description

    @property
    def preset_names(self) -> tuple[str, ...]:
        return tuple(PRESETS)

    def preset(self, name: str):
        return rpo_preset(name, self.name)

    def build(self, settings, callbacks=None, gpu: bool = False):
        if gpu:
            self.check_run_options(gpu=True)
        return build_algorithm(settings, callbacks=callbacks)

    def env_steps(self, algo) -> int:
        return env_steps_of(algo)

    def iteration_row(self, algo, result: dict, seconds: float, settings) -> dict:
        return iteration_row(algo, result, seconds, settings)

    def evaluate(self, algo, settings, episodes: int | None = None, video: Path | None = None,
                 video_frames: int = 500) -> dict:
        if video is not None:
            self.check_run_options(video_frames=video_frames or 1)
        return evaluate(algo, settings, episodes)

    def video(self, run_dir: Path, out: Path, steps: int = 1000, seed: int = 0, fps: int = 30,
              size=None, with_reward: bool = False) -> dict:
        from tadpol.agents.rpo.video import render_policy_video

        return render_policy_video(run_dir, out, steps=steps, seed=seed, fps=fps, size=size,
                                   with_reward=with_reward)

    def policy(self, run_dir: Path):
        from tadpol.agents.rpo.policy import trained_policy

        return trained_policy(run_dir)

    def speed_benchmark(self, settings) -> SpeedBenchmark:
        # benchmarks/train_speed.py's ground-truth row: RPO on Gymnasium Hopper, no rendering.
        return SpeedBenchmark(file="bench_train.md", match={"row": "tadpol-gt"},
                              label="tadpol-gt (hopper, CPU)")


RPO = RPOAgent("rpo", "RPO", "RPO (alpha from the preset, CleanRL's 0.5)")
PPO = RPOAgent("ppo", "PPO", "PPO (RPO with alpha 0)")

