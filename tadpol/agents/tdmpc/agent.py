"""The `tdmpc` agent (tadpol.agents.base.Agent): TD-MPC trained by tadpol.agents.train's loop.

`steps` counts env (control) steps, as TD-MPC's curves do: with the dog's action repeat 2, 1M env
steps are 500k agent steps. Rewards are relabelled by the same `RewardRelabeler` callback as the
PPO runs (tadpol.agents.relabel), inside the env runners, before the episodes reach the replay.
Evaluation rows (`eval/...`) use the planner's mean action on a fresh env with the ground-truth
reward; on the dog they add `eval/dog-run_return_mean` (the paper's Table 3 metric),
`eval/dog-walk_return_mean` and `eval/dog-stand_return_mean` of the same episodes
(tadpol.agents.tdmpc.evaluate). One iteration = `rollout_steps` agent steps per env. With
`video_frames > 0` the run folder also holds `video.mp4` of the final policy.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from tadpol.agents.base import Agent, SpeedBenchmark
from tadpol.agents.tdmpc.presets import PRESETS
from tadpol.agents.tdmpc.presets import preset as tdmpc_preset
from tadpol.errors import TadpolError

# The evaluation episodes' seeds (and the planner's noise in them) start here.
EVAL_SEED_OFFSET = 1_000_000

LOSS_KEYS = {"consistency_loss": "losses/consistency_loss", "reward_loss": "losses/reward_loss",
             "value_loss": "losses/value_loss", "policy_loss": "losses/policy_loss",
             "model_loss": "losses/model_loss", "q_mean": "losses/q_mean",
             "td_target_mean": "losses/td_target_mean"}


def seed_env_steps(settings) -> int:
    """Env steps TD-MPC acts at random before it learns (seed_steps agent steps x action repeat):
    a budget at or below this trains on random actions only."""
    return int(settings.hyperparameters["seed_steps"]) * int(settings.env_options.get("action_repeat", 1))


def seed_steps_problem(settings) -> str | None:
    """One line saying that the whole budget is seed steps, or None when some learning is left."""
    seeds = seed_env_steps(settings)
    if settings.steps > seeds:
        return None
    agent_steps = settings.hyperparameters["seed_steps"]
    return (f"{settings.steps} env steps are all TD-MPC seed steps (random actions; preset "
            f"{settings.preset!r}: {agent_steps} agent steps x action repeat {seeds // agent_steps} "
            f"= {seeds} env steps)")


def hyperparameters_of(settings):
    from tadpol.agents.tdmpc.presets import TDMPCPreset

    return TDMPCPreset.from_dict(settings.hyperparameters)


def build_tdmpc(settings, callbacks=None, gpu: bool = False):
    """The TDMPC Algorithm for `settings` (Ray must be up); `callbacks` replaces the relabeller
    (a list whose last item should be the relabel_callback)."""
    import tadpol.envs as tenvs
    from tadpol.agents.relabel import relabel_callback_for
    from tadpol.agents.tdmpc.config import tdmpc_config

    tenvs.register_rllib()
    hp = hyperparameters_of(settings)
    relabel = relabel_callback_for(settings)
    if gpu:  # the (local) learner and one remote env runner (planning) share the GPU
        hp = hp.replace(num_env_runners=max(1, hp.num_env_runners))
    config = tdmpc_config(f"tadpol/{settings.env}", settings.env_options, hp, seed=settings.seed,
                          callbacks=callbacks if callbacks is not None else relabel,
                          num_gpus_per_learner=1 if gpu else 0,
                          num_gpus_per_env_runner=(0.5 / hp.num_env_runners) if gpu else 0)
    return config.build_algo()


def tdmpc_row(algo, result: dict, stats, seconds: float, relabelled: bool) -> dict:
    """The PPO runs' iteration row (tadpol.agents.metrics.iteration_row) with TD-MPC's losses,
    env steps counted in control steps, and the planning / update split of the time."""
    from tadpol.agents.metrics import _scalar, iteration_row

    learner = result.get("learners", {}).get("default_policy", {})
    row = iteration_row(algo.iteration, algo.env_steps, seconds, stats, {}, relabelled=relabelled)
    timings = algo.last_timings
    agent_steps = timings.get("agent_steps", 0)
    repeat = algo.env_steps // max(algo.agent_steps, 1) if algo.agent_steps else 1
    row["charts/env_steps_per_s"] = agent_steps * repeat / seconds if seconds > 0 else None
    row["charts/agent_steps_per_s"] = agent_steps / seconds if seconds > 0 else None
    row["charts/sample_s"] = round(timings.get("sample_s", 0.0), 4)
    row["charts/update_s"] = round(timings.get("update_s", 0.0), 4)
    row["charts/gradient_steps"] = algo.gradient_steps
    row["charts/agent_steps"] = algo.agent_steps
    row["charts/replay_size"] = len(algo.replay)
    if learner.get("default_optimizer_learning_rate") is not None:
        row["charts/learning_rate"] = _scalar(learner["default_optimizer_learning_rate"])
    if timings.get("updates"):
        for key, name in LOSS_KEYS.items():
            if key in learner:
                row[name] = _scalar(learner[key])
    return row


def evaluate_run(algo, settings, episodes: int | None = None, video: Path | None = None,
                 video_frames: int = 500) -> dict:
    """Deterministic evaluation of `algo`'s planner (module docstring); the planner's noise
    generator is put back afterwards, so evaluating leaves training's draws as they were."""
    from tadpol.agents.tdmpc.evaluate import evaluate

    module = algo.inference_module()
    generator_state = module.generator().get_state()
    module.seed(settings.seed + EVAL_SEED_OFFSET)
    try:
        options = dict(settings.env_options)
        if video is not None:  # a film for people: never the reward model's 32 px frames
            options["size"] = max(int(options.get("size") or 0), 128)
        row = evaluate(module, settings.env, options, episodes or settings.eval_episodes or 1,
                       seed=settings.seed + EVAL_SEED_OFFSET, video=video, video_frames=video_frames)
    finally:
        module.generator().set_state(generator_state)
    row["eval/env_steps"] = algo.env_steps
    return row


def render_tdmpc_video(run_dir: Path, out: Path, steps: int = 1000, seed: int = 0, fps: int = 30,
                       size=None) -> dict:
    """`tadpol video` for a TD-MPC run: the newest checkpoint's planner (mean action, ground-
    truth env) for `steps` frames, episodes restarting when they end."""
    from tadpol.agents.tdmpc.evaluate import rollout, tap_dog_rewards, write_video
    from tadpol.agents.train import ensure_ray, latest_checkpoint, read_settings, restore_checkpoint
    from tadpol.envs import make

    run_dir = Path(run_dir)
    settings = read_settings(run_dir)
    if settings.agent != TDMPC.name:
        raise TadpolError(f"{run_dir} is a {settings.agent!r} run, not a TD-MPC one")
    checkpoint = latest_checkpoint(run_dir)
    if checkpoint is None:
        raise TadpolError(f"{run_dir} has no checkpoint to render")
    options = dict(settings.env_options, render=False)
    if size is not None:
        options["size"] = size
    env = make(settings.env, **options)
    ensure_ray()
    algo = build_tdmpc(dataclasses.replace(settings, use_service=False))
    frames: list = []
    rows: list = []
    try:
        restore_checkpoint(algo, checkpoint, resuming=False)
        module = algo.inference_module()
        module.seed(seed)
        tap = tap_dog_rewards(env) if settings.env.startswith("dog-") else None
        k = 0
        while len(frames) < steps:
            rows += rollout(module, env, 1, seed + k, tap=tap, frames=frames, max_frames=steps)
            k += 1
    finally:
        algo.stop()
        env.close()
    write_video(Path(out), frames, fps)
    return {"frames": len(frames), "episodes": len(rows),
            "gt_returns": [round(r["episode_return_gt"], 3) for r in rows], "note": settings.note}


class TDMPCAgent(Agent):
    name = "tdmpc"
    label = "TD-MPC"
    description = "TD-MPC (the paper's agent for the dog)"
    default_preset = "small"
    progress_label = "tdmpc"
    trains_on_gpu = True
    records_video = True
    budget_advice = "give more --steps or a smaller --hp seed_steps=N"

    @property
    def preset_names(self) -> tuple[str, ...]:
        return tuple(PRESETS)

    def preset(self, name: str):
        return tdmpc_preset(name)

    def run_env_options(self, env: str, hp, options: dict) -> dict:
        # The dog acts every `action_repeat` control steps (the TD-MPC paper's 2 for the dog).
        if env.startswith("dog-"):
            options.setdefault("action_repeat", hp.action_repeat)
        return options

    def budget_problem(self, settings) -> str | None:
        # TD-MPC acts at random for its first seed_steps agent steps: a budget inside them learns nothing.
        return seed_steps_problem(settings)

    def prepare_process(self, settings) -> None:
        import torch

        # The driver holds the learner: its torch threads are the preset's.
        torch.set_num_threads(hyperparameters_of(settings).torch_threads)

    def build(self, settings, callbacks=None, gpu: bool = False):
        return build_tdmpc(settings, callbacks=callbacks, gpu=gpu)

    def env_steps(self, algo) -> int:
        return int(algo.env_steps)

    def iteration_row(self, algo, result: dict, seconds: float, settings) -> dict:
        from tadpol.agents.metrics import SampleStats

        stats = algo.drain_sample_stats() or SampleStats()
        return tdmpc_row(algo, result, stats, seconds, relabelled=settings.relabels)

    def evaluate(self, algo, settings, episodes: int | None = None, video: Path | None = None,
                 video_frames: int = 500) -> dict:
        return evaluate_run(algo, settings, episodes=episodes, video=video, video_frames=video_frames)

    def summary_extras(self, algo) -> dict:
        return {"agent_steps": algo.agent_steps, "gradient_steps": algo.gradient_steps}

    def counts_text(self, summary: dict) -> str:
        return f"{summary['agent_steps']} agent steps, {summary['iterations']} iterations"

    def eval_text(self, final_eval: dict) -> str:
        return "".join(f", dog-{t} {final_eval[f'eval/dog-{t}_return_mean']:.4g}" for t in ("run", "walk", "stand")
                       if final_eval.get(f"eval/dog-{t}_return_mean") is not None)

    def video(self, run_dir: Path, out: Path, steps: int = 1000, seed: int = 0, fps: int = 30,
              size=None, with_reward: bool = False) -> dict:
        self.check_video_options(run_dir, with_reward=with_reward)
        return render_tdmpc_video(run_dir, out, steps=steps, seed=seed, fps=fps, size=size)

    def policy(self, run_dir: Path):
        raise TadpolError(f"{run_dir} is a TD-MPC run: rolling out its planner on its own is not "
                          "supported; give an RPO/PPO run")

    def speed_benchmark(self, settings) -> SpeedBenchmark:
        # benchmarks/tdmpc_speed.py's row of the run's preset (per device).
        return SpeedBenchmark(file="bench_tdmpc.md", match={"preset": settings.preset},
                              label=f"preset {settings.preset} on {{device}}", planning_columns=True)

    def sampling_runners(self, settings) -> int:
        return max(1, int(settings.hyperparameters.get("num_env_runners", 0)))


TDMPC = TDMPCAgent()
