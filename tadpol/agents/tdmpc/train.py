"""Train TD-MPC from a text prompt (or the env's reward): one run, one folder, like the PPO runs.

    settings = tdmpc_settings(env="dog-run", reward="tadpol", prompt="a dog walking",
                              steps=1_000_000, preset="dog", reward_spec=spec)
    summary = train_tdmpc(settings, Path("runs/dog-walking"))            # or resume=True

The run folder is tadpol.agents.train's (config.json, metrics.jsonl, tb/, checkpoints/,
summary.json), plus `video.mp4` of the final policy when `video_frames > 0`. `steps` counts env
(control) steps, as TD-MPC's curves do: with the dog's action repeat 2, 1M env steps are 500k
agent steps. Rewards are relabelled by the same `RewardRelabeler` callback as the PPO runs
(tadpol.agents.relabel), inside the env runners, before the episodes reach the replay. Evaluation
rows (`eval/...`, every `eval_every` iterations and at the end) use the planner's mean action on a
fresh env with the ground-truth reward; on the dog they add `eval/dog-run_return_mean` (the
paper's Table 3 metric), `eval/dog-walk_return_mean` and `eval/dog-stand_return_mean` of the same
episodes (tadpol.agents.tdmpc.evaluate). One iteration = `rollout_steps` agent steps per env.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

from tadpol.errors import TadpolError

AGENT = "tdmpc"

# The paper's Dog prompts (appendix B); the last one trains with the velocity bonus (B.4).
DOG_PROMPTS = (
    ("a dog walking", {}),
    ("a dog standing", {}),
    ("a dog standing on its hind legs", {}),
    ("a dog chasing its tail", {}),
    ("a dog rolling on the ground", {"velocity_weight": 1.0}),
)

LOSS_KEYS = {"consistency_loss": "losses/consistency_loss", "reward_loss": "losses/reward_loss",
             "value_loss": "losses/value_loss", "policy_loss": "losses/policy_loss",
             "model_loss": "losses/model_loss", "q_mean": "losses/q_mean",
             "td_target_mean": "losses/td_target_mean"}


def tdmpc_settings(*, env: str, reward: str, prompt: str | None, steps: int, seed: int = 0,
                   preset: str = "small", overrides: dict | None = None, reward_spec=None,
                   shaping=None, render: dict | None = None, env_options: dict | None = None,
                   **kwargs):
    """A RunSettings (tadpol.agents.train) for a TD-MPC run: `agent="tdmpc"`, the TD-MPC preset
    with `overrides` as `hyperparameters`, and the dog's action repeat in the env options.
    `env_options` adds env options (e.g. the dog's time_limit) to the render options. Takes
    RunSettings.create's keywords (use_service, eval_every, eval_episodes, checkpoint_every)."""
    from tadpol.agents.tdmpc.config import TDMPCPreset
    from tadpol.agents.tdmpc.config import preset as get_preset
    from tadpol.agents.train import RunSettings, check_run_inputs, reward_env_options

    prompt, reward_spec, shaping = check_run_inputs(env, reward, steps, prompt, reward_spec,
                                                    shaping, kwargs)
    hp = get_preset(preset)
    if overrides:
        hp = TDMPCPreset.from_dict({**hp.to_dict(), **overrides})
    options = reward_env_options({**(render or {}), **(env_options or {})}, reward_spec)
    if env.startswith("dog-"):
        options.setdefault("action_repeat", hp.action_repeat)
    return RunSettings(env=env, reward=reward, prompt=prompt, steps=int(steps), seed=int(seed),
                       agent=AGENT, preset=preset, hyperparameters=hp.to_dict(),
                       reward_spec=reward_spec.to_dict() if reward_spec is not None else None,
                       shaping=dataclasses.asdict(shaping), env_options=options, **kwargs)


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
    from tadpol.agents.tdmpc.config import TDMPCPreset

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


def train_tdmpc(settings, run_dir: Path, resume: bool = False, progress: bool = True,
                callbacks=None, on_iteration=None, video_frames: int = 0, gpu: bool = False) -> dict:
    """Run (or resume) a TD-MPC run to `settings.steps` env steps; returns the summary dict
    (the same keys as tadpol.agents.train.train's)."""
    import torch

    from tadpol.agents.metrics import RunLog, truncate_rows
    from tadpol.agents.relabel import SampleStats
    from tadpol.agents.train import (
        check_reward_model,
        check_run_dir,
        ensure_ray,
        latest_checkpoint,
        restore_checkpoint,
        save_checkpoint,
        write_config,
    )
    from tadpol.io import write_json

    if settings.agent != AGENT:
        raise TadpolError(f"train_tdmpc trains agent {AGENT!r}, the settings say {settings.agent!r}")
    run_dir = Path(run_dir)
    checkpoint = check_run_dir(run_dir, settings, resume)
    hp = hyperparameters_of(settings)
    torch.set_num_threads(hp.torch_threads)
    ensure_ray()
    check_reward_model(settings)
    algo = build_tdmpc(settings, callbacks=callbacks, gpu=gpu)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        if checkpoint is not None:
            restore_checkpoint(algo, checkpoint)
            truncate_rows(run_dir, algo.env_steps)
        write_config(run_dir, settings, resumed_from=checkpoint.name if checkpoint else None)
        log = RunLog(run_dir, note=settings.note)
        bar = _progress(settings.steps, algo.env_steps, progress)
        best, last_eval = None, None
        try:
            while algo.env_steps < settings.steps:
                start = time.perf_counter()
                result = algo.train()
                seconds = time.perf_counter() - start
                stats = algo.drain_sample_stats() or SampleStats()
                row = tdmpc_row(algo, result, stats, seconds, relabelled=settings.relabels)
                if row.get("charts/gt_return_max") is not None:
                    best = max(best if best is not None else -math.inf, row["charts/gt_return_max"])
                if settings.eval_every and algo.iteration % settings.eval_every == 0:
                    last_eval = evaluate_run(algo, settings)
                    row.update(last_eval)
                log.write(row)
                if settings.checkpoint_every and algo.iteration % settings.checkpoint_every == 0:
                    save_checkpoint(algo, run_dir, algo.env_steps)
                if on_iteration is not None:
                    on_iteration(algo, row)
                bar.update(algo.env_steps - bar.n)
            steps_done = algo.env_steps
            if settings.eval_episodes and (last_eval is None or last_eval["eval/env_steps"] != steps_done):
                last_eval = evaluate_run(algo, settings)
                log.write({"iteration": algo.iteration, "env_steps": steps_done, **last_eval})
            if video_frames > 0:
                evaluate_run(algo, settings, episodes=1, video=run_dir / "video.mp4",
                             video_frames=video_frames)
            save_checkpoint(algo, run_dir, steps_done)
        finally:
            bar.close()
            log.close()
        summary = {"env_steps": algo.env_steps, "agent_steps": algo.agent_steps,
                   "iterations": algo.iteration, "gradient_steps": algo.gradient_steps,
                   "best_training_gt_return": best, "note": settings.note,
                   "final_eval": last_eval, "checkpoint": str(latest_checkpoint(run_dir))}
        write_json(run_dir / "summary.json", summary)
        return summary
    finally:
        algo.stop()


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
    """Deterministic evaluation of `algo`'s planner (module docstring)."""
    from tadpol.agents.tdmpc.evaluate import evaluate

    module = algo.inference_module()
    generator_state = module.generator().get_state()
    module.seed(settings.seed + 1_000_000)
    try:
        options = dict(settings.env_options)
        if video is not None:
            options.setdefault("size", 128)
        row = evaluate(module, settings.env, options, episodes or settings.eval_episodes or 1,
                       seed=settings.seed + 1_000_000, video=video, video_frames=video_frames)
    finally:
        module.generator().set_state(generator_state)
    row["eval/env_steps"] = algo.env_steps
    return row


def run_tdmpc(env: str, steps: int, seed: int, out: Path, preset: str = "small", reward: str = "gt",
              prompt: str | None = None, reward_spec=None, shaping=None, overrides=None,
              resume: bool = False, progress: bool = True, video_frames: int = 0, **kwargs) -> dict:
    """One call from arguments to a finished run folder (tdmpc_settings + train_tdmpc)."""
    settings = tdmpc_settings(env=env, reward=reward, prompt=prompt, steps=steps, seed=seed,
                              preset=preset, overrides=overrides, reward_spec=reward_spec,
                              shaping=shaping, **kwargs)
    return train_tdmpc(settings, Path(out), resume=resume, progress=progress,
                       video_frames=video_frames)


def dog_experiments(out: Path, steps: int, seed: int = 0, preset: str = "small",
                    family: str = "tadpol", profile: str = "local", env: str = "dog-run",
                    prompts=DOG_PROMPTS, video_frames: int = 500, **kwargs) -> list[dict]:
    """The paper's Dog runs: one TD-MPC run per prompt under `out/<slug>/`, and
    `out/dog_results.csv` with each policy's ground-truth dog-run (Table 3), dog-walk and
    dog-stand returns and the stand-in note where the reward model is a stub or tiny one."""
    import csv
    import re

    from tadpol.rewards.shaping import ShapingSpec
    from tadpol.rewards.spec import RewardSpec

    out = Path(out)
    rows = []
    for prompt, shaping in prompts:
        slug = re.sub(r"[^a-z0-9]+", "-", prompt.lower()).strip("-")
        spec = RewardSpec(family=family, prompt=prompt, seed=seed, profile=profile)
        summary = run_tdmpc(env, steps, seed, out / slug, preset=preset, reward=family,
                            prompt=prompt, reward_spec=spec, shaping=ShapingSpec(**shaping),
                            video_frames=video_frames, **kwargs)
        final = summary.get("final_eval") or {}
        rows.append({"prompt": prompt, "shaping": ",".join(f"{k}={v}" for k, v in shaping.items()),
                     "env_steps": summary["env_steps"],
                     "dog_run_return": final.get("eval/dog-run_return_mean"),
                     "dog_walk_return": final.get("eval/dog-walk_return_mean"),
                     "dog_stand_return": final.get("eval/dog-stand_return_mean"),
                     "note": summary.get("note") or ""})
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "dog_results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return rows


def _progress(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="step", unit_scale=True, dynamic_ncols=True,
                disable=not enabled, desc="tdmpc")


# --- `tadpol train --agent tdmpc` ---------------------------------------------------------------

CLI_DEFAULT_PRESET = "cleanrl"
"""The PPO parser's --preset default; for --agent tdmpc it means the `small` preset."""


def settings_from_args(args):
    """tadpol.agents.commands.settings_from_args for `--agent tdmpc` (same flags; `--preset`
    names a TD-MPC preset, the PPO default `cleanrl` meaning `small`; `--hp` TD-MPC fields)."""
    from tadpol.agents.commands import (
        env_options_from_args,
        parse_hyperparameters,
        reward_spec_of_args,
        shaping_from_args,
    )
    from tadpol.agents.tdmpc.config import TDMPC_V1
    from tadpol.envs.commands import render_options

    spec = reward_spec_of_args(args)
    preset = "small" if args.preset == CLI_DEFAULT_PRESET else args.preset
    return tdmpc_settings(
        env=args.env, reward=args.reward, prompt=args.prompt, steps=args.steps, seed=args.seed,
        preset=preset, overrides=parse_hyperparameters(args.hp, TDMPC_V1), reward_spec=spec,
        shaping=shaping_from_args(args), render=render_options(args),
        env_options=env_options_from_args(args), use_service=args.use_service, eval_every=args.eval_every,
        eval_episodes=args.eval_episodes, checkpoint_every=args.checkpoint_every)


def run_train(args) -> int:
    """The `tadpol train` handler for `--agent tdmpc` (tadpol.agents.commands.run_train's twin)."""
    from tadpol.agents.train import check_run_dir

    settings = settings_from_args(args)
    check_run_dir(args.out, settings, args.resume)  # refuse a bad --out before Ray starts
    if settings.note:
        print(f"NOTE: {settings.note}")
    problem = seed_steps_problem(settings)
    if problem:  # allowed (a smoke run), but said: the policy it saves learned nothing
        print(f"WARNING: {problem}: nothing is learned; give more --steps or a smaller --hp seed_steps=N")
    summary = train_tdmpc(settings, args.out, resume=args.resume, progress=args.progress,
                          video_frames=int(getattr(args, "video_frames", 0) or 0))
    final = summary.get("final_eval") or {}
    dog = "".join(f", dog-{t} {final[f'eval/dog-{t}_return_mean']:.4g}" for t in ("run", "walk", "stand")
                  if final.get(f"eval/dog-{t}_return_mean") is not None)
    print(f"trained {summary['env_steps']} env steps ({summary['agent_steps']} agent steps, "
          f"{summary['iterations']} iterations) into {args.out}; eval gt return "
          f"{final.get('eval/gt_return_mean')}{dog}, best training episode "
          f"{summary['best_training_gt_return']}" + (f"  [{settings.note}]" if settings.note else ""))
    return 0


def render_tdmpc_video(run_dir: Path, out: Path, steps: int = 1000, seed: int = 0, fps: int = 30,
                       size=None) -> dict:
    """`tadpol video` for a TD-MPC run: the newest checkpoint's planner (mean action, ground-
    truth env) for `steps` frames, episodes restarting when they end."""
    import dataclasses

    from tadpol.agents.tdmpc.evaluate import rollout, tap_dog_rewards, write_video
    from tadpol.agents.train import ensure_ray, latest_checkpoint, read_settings, restore_checkpoint
    from tadpol.envs import make

    run_dir = Path(run_dir)
    settings = read_settings(run_dir)
    if settings.agent != AGENT:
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
