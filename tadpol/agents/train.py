"""Train a policy from a text prompt (or the env's own reward): one run, one folder.

    settings = RunSettings.create(env="hopper", reward="tadpol", prompt="a person hopping", ...)
    summary = train(settings, Path("runs/hopper-hop"))                # or resume=True

One loop for every agent (`settings.agent`, one of tadpol.agents.registry's): it asks the agent
(tadpol.agents.base.Agent) for the Algorithm, its env steps, each iteration's row, the evaluation
and the summary's extra keys; the run folder, resume, checkpoints and cadences are the same for all.

The run folder:

    config.json       the resolved settings (every hyperparameter), library versions, the
                      stand-in note for stub/tiny reward models
    metrics.jsonl     one row per iteration (tadpol.agents.metrics), `eval/...` rows between
    tb/               TensorBoard
    checkpoints/      Algorithm.save_to_path() folders `step_<N>`; `latest` names the newest
    summary.json      the last evaluation and the best training return, written at the end
    video.mp4         the final policy, when train(video_frames=N > 0) (agents that record video)

A resumed run rebuilds the same Algorithm from config.json, restores the newest checkpoint
(module weights, Adam state, observation and reward normaliser statistics, step counters) and
continues to `--steps` total env steps; rows logged after that checkpoint are dropped and redone.
The learning rate anneals to 0 at the run's `steps`: resuming with a larger `--steps` stretches
the rest of the schedule. Not saved, so not continued: the envs' state and RNG (episodes restart
at the resume, from the run's first reset seeds) and torch's global RNG (building the Algorithm
seeds it again, so the learner's minibatch order and RPO's perturbations repeat the draws of the
run's start). A resumed run therefore equals an uninterrupted one restarted the same way at that
checkpoint, bit for bit (tests/test_reproducible_runs.py), not the uninterrupted run itself.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from tadpol.errors import TadpolError, choices_error
from tadpol.rewards.kinds import GT, NON_TEXT_REWARDS, shaping_problem

CHECKPOINTS = "checkpoints"
KEEP_CHECKPOINTS = 2
# What a resumed run must share with the run in the folder (everything but the budget and
# the logging cadence).
IDENTITY_FIELDS = ("env", "reward", "prompt", "seed", "agent", "preset", "hyperparameters",
                   "reward_spec", "shaping", "env_options")


@dataclass(frozen=True)
class RunSettings:
    """Everything that defines a training run (written to config.json as is)."""

    env: str
    reward: str
    prompt: str | None
    steps: int
    seed: int = 0
    agent: str = "rpo"
    preset: str = "cleanrl"
    hyperparameters: dict = field(default_factory=dict)   # the agent's preset, to_dict()
    reward_spec: dict | None = None                        # RewardSpec.to_dict(); None for gt, none, constant
    shaping: dict = field(default_factory=dict)            # ShapingSpec fields
    env_options: dict = field(default_factory=dict)        # tadpol.envs.make options
    use_service: bool = True
    eval_every: int = 10
    """deterministic evaluation every K iterations (0: only at the end)"""
    eval_episodes: int = 5
    """episodes per deterministic evaluation"""
    checkpoint_every: int = 10
    """checkpoint every K iterations (and always at the end)"""

    @classmethod
    def create(cls, *, env: str, reward: str, prompt: str | None, steps: int, seed: int = 0,
               agent: str = "rpo", preset: str | None = None, **kwargs) -> RunSettings:
        """Validate and resolve through the agent (tadpol.agents.base.Agent.settings): its preset
        (its default when None) with `overrides` applied, the reward spec (built by the caller for
        text rewards), rendering switched on exactly when a text reward needs it."""
        from tadpol.agents.registry import agent_named

        return agent_named(agent).settings(env=env, reward=reward, prompt=prompt, steps=steps,
                                           seed=seed, preset=preset, **kwargs)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> RunSettings:
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})

    @property
    def relabels(self) -> bool:
        """Whether the learner's rewards are replaced (a text reward, or a fixed score and shaping)."""
        return self.reward != GT

    def identity(self) -> dict:
        return json.loads(json.dumps({k: getattr(self, k) for k in IDENTITY_FIELDS}, default=str))

    @property
    def hp(self):
        """The hyperparameters as the agent's preset dataclass."""
        from tadpol.agents.registry import agent_named

        return agent_named(self.agent).hyperparameters(self)

    @property
    def spec(self):
        from tadpol.rewards.spec import RewardSpec

        return RewardSpec.from_dict(self.reward_spec) if self.reward_spec else None

    @property
    def note(self) -> str | None:
        from tadpol.rewards.profiles import stand_in_note

        return stand_in_note(self.spec) if self.spec is not None else None


def check_run_inputs(env: str, reward: str, steps, prompt, reward_spec, shaping, kwargs: dict):
    """What every agent's settings check alike: the env, the reward family, the budget, a spec
    for a text reward, the logging cadences. Returns (prompt, reward_spec, shaping) resolved
    (no prompt or spec for the ground truth; shaping off by default)."""
    from tadpol.envs import ENV_NAMES
    from tadpol.rewards.shaping import ShapingSpec
    from tadpol.rewards.spec import FAMILIES

    if env not in ENV_NAMES:
        raise choices_error("env", env, ENV_NAMES)
    if reward not in NON_TEXT_REWARDS and reward not in FAMILIES:
        raise choices_error("reward", reward, (*NON_TEXT_REWARDS, *FAMILIES))
    if isinstance(steps, bool) or not isinstance(steps, int) or steps <= 0:
        raise TadpolError(f"--steps must be a positive number of env steps, got {steps}")
    shaping = shaping or ShapingSpec()
    if reward in NON_TEXT_REWARDS:
        reward_spec, prompt = None, None
        problem = shaping_problem(reward, shaping.velocity_weight, shaping.c1,
                                  names=("--velocity-weight W", "--variance-c1"))
        if problem:
            raise TadpolError(problem)
    elif reward_spec is None:
        raise TadpolError(f"the {reward!r} reward needs a reward spec (and a --prompt)")
    for name in ("eval_every", "eval_episodes", "checkpoint_every"):
        if int(kwargs.get(name, 1)) < 0:
            raise TadpolError(f"--{name.replace('_', '-')} must be 0 or more")
    return prompt, reward_spec, shaping


def reward_env_options(options: dict | None, reward_spec) -> dict:
    """The env options a run's reward needs, on top of `options`: frames rendered only for a
    pixel reward (from the view its model was trained on, where it says), states only for a state
    reward (Text2Reward), neither for the ground truth."""
    from tadpol.rewards.pocket import with_model_view

    options = dict(options or {})
    kind = reward_spec.input_kind if reward_spec is not None else None
    if kind == "frames":
        options = with_model_view(options, [reward_spec])
    options["render"] = kind == "frames"
    options["state"] = kind == "state"
    return options


# --- the run folder -------------------------------------------------------------------------------

def read_settings(run_dir: Path) -> RunSettings:
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise TadpolError(f"{run_dir} is not a tadpol run folder (no config.json)")
    return RunSettings.from_dict(json.loads(path.read_text())["settings"])


def latest_checkpoint(run_dir: Path) -> Path | None:
    pointer = Path(run_dir) / CHECKPOINTS / "latest"
    if not pointer.exists():
        return None
    path = pointer.parent / pointer.read_text().strip()
    return path if path.is_dir() else None


def restore_checkpoint(algo, checkpoint: Path, resuming: bool = True) -> None:
    """algo.restore_from_path, or one line naming the unreadable checkpoint and what to do.
    A resume calls it before writing anything, so a refused one leaves the run folder as it was."""
    checkpoint = Path(checkpoint)
    try:
        algo.restore_from_path(str(checkpoint.resolve()))
    except Exception as error:  # noqa: BLE001 - unpickling and pyarrow raise many types
        earlier = sorted(p.name for p in checkpoint.parent.glob("step_*") if p != checkpoint)
        to_use = (f"write an earlier checkpoint's name ({', '.join(earlier[-2:])}) into "
                  f"{checkpoint.parent / 'latest'} to use it" if earlier else "no earlier checkpoint is kept")
        fresh = "; or start again in a fresh --out folder" if resuming else ""
        raise TadpolError(f"checkpoint {checkpoint} is unreadable ({type(error).__name__}): "
                          f"{to_use}{fresh}") from None


def check_run_dir(run_dir: Path, settings: RunSettings, resume: bool) -> Path | None:
    """Refuse a folder that holds something else; return the checkpoint to resume from.

    Touches nothing: every refusal leaves the folder exactly as it was.
    """
    run_dir = Path(run_dir)
    has_files = run_dir.is_dir() and any(run_dir.iterdir())
    if run_dir.exists() and not run_dir.is_dir():
        raise TadpolError(f"--out {run_dir} is a file, not a run folder")
    if not resume:
        if (run_dir / "config.json").exists():
            raise TadpolError(f"--out {run_dir} holds another run; pass --resume to continue it, "
                              "or choose another --out")
        if has_files:
            raise TadpolError(f"--out {run_dir} is not empty and holds no tadpol run; choose "
                              "another --out")
        return None
    if not (run_dir / "config.json").exists():
        raise TadpolError(f"nothing to resume in {run_dir} (no config.json); drop --resume to "
                          "start a new run there")
    old = read_settings(run_dir)
    mine, theirs = settings.identity(), old.identity()
    for key in IDENTITY_FIELDS:
        if mine[key] != theirs[key]:
            raise TadpolError(f"--resume: this run's {key} ({json.dumps(mine[key])[:80]}) differs "
                              f"from the run in {run_dir} ({json.dumps(theirs[key])[:80]})")
    checkpoint = latest_checkpoint(run_dir)
    if checkpoint is None:
        raise TadpolError(f"--resume: {run_dir} has no checkpoint yet; remove the folder to start over")
    return checkpoint


def write_config(run_dir: Path, settings: RunSettings, resumed_from: str | None = None) -> None:
    import gymnasium
    import ray
    import torch

    from tadpol.io import write_json

    path = Path(run_dir) / "config.json"
    history = []
    if path.exists():
        history = json.loads(path.read_text()).get("resumes", [])
    if resumed_from is not None:
        history.append({"from": resumed_from, "steps": settings.steps, "time": time.time()})
    write_json(path, {
        "settings": settings.to_dict(),
        "note": settings.note,
        "versions": {"ray": ray.__version__, "torch": torch.__version__,
                     "gymnasium": gymnasium.__version__},
        "resumes": history,
    })


def save_checkpoint(algo, run_dir: Path, env_steps: int) -> Path:
    """Algorithm.save_to_path into checkpoints/step_<N> (written aside in .partial_<N>, then
    renamed), point `latest` at it, keep the newest KEEP_CHECKPOINTS; folders that interrupted
    checkpoints left behind are removed."""
    from tadpol.io import write_json, write_text

    root = Path(run_dir) / CHECKPOINTS
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"step_{env_steps:010d}"
    tmp = root / f".partial_{env_steps:010d}"
    # A checkpoint that a crash or a kill interrupted left its folder behind, possibly of another
    # step than this one; one process writes a run's checkpoints, so none of them is in progress.
    for stale in root.glob(".partial_*"):
        shutil.rmtree(stale, ignore_errors=True)
    algo.save_to_path(str(tmp.resolve()))
    write_json(tmp / "tadpol.json", {"env_steps": env_steps, "iteration": algo.iteration})
    # The same step saved again (a run's last save often repeats its last periodic one): the old
    # folder is renamed aside and removed only after the new one is in its place, so that a kill
    # while it is being deleted leaves `latest` on a whole checkpoint.
    replaced = root / f".partial_replaced_{env_steps:010d}"
    if final.exists():
        os.replace(final, replaced)
    os.replace(tmp, final)
    write_text(root / "latest", final.name + "\n")
    shutil.rmtree(replaced, ignore_errors=True)
    kept = sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith("step_"))
    for old in kept[:-KEEP_CHECKPOINTS]:
        shutil.rmtree(old, ignore_errors=True)
    return final


# --- the algorithm --------------------------------------------------------------------------------

def ensure_ray() -> None:
    import ray

    if not ray.is_initialized():
        from tadpol.cluster import init_ray

        init_ray(include_dashboard=False, log_to_driver=False, configure_logging=False)


def check_reward_model(settings: RunSettings) -> None:
    """Score one blank frame before anything is written, so a missing or unloadable reward
    model is refused in one line with the run folder untouched (instead of after the first
    rollout)."""
    spec = settings.spec
    if spec is None or spec.input_kind != "frames":
        return
    import numpy as np

    from tadpol.service import RewardClient

    RewardClient(spec, use_service=settings.use_service).score(
        np.zeros((1, 16, 16, 3), np.uint8), [0], [0])


def train(settings: RunSettings, run_dir: Path, resume: bool = False, progress: bool = True,
          callbacks=None, on_iteration=None, video_frames: int = 0, gpu: bool = False) -> dict:
    """Run (or resume) training of the settings' agent (tadpol.agents.registry) to
    `settings.steps` env steps; returns the summary dict.

    `callbacks` replaces the relabeller (Agent.build); `on_iteration(algo, row)` is called after
    every iteration (tests, sweeps); `video_frames > 0` writes `video.mp4` of the final policy
    (agents that record evaluation video); `gpu` puts the learner on a GPU (agents that can)."""
    from tadpol.agents.metrics import RunLog, truncate_rows
    from tadpol.agents.registry import agent_named
    from tadpol.io import write_json

    agent = agent_named(settings.agent)
    agent.check_run_options(gpu=gpu, video_frames=video_frames)
    run_dir = Path(run_dir)
    checkpoint = check_run_dir(run_dir, settings, resume)
    agent.prepare_process(settings)
    if settings.spec is not None:
        from tadpol.rewards import check_model_folder

        check_model_folder(settings.spec)  # before Ray starts: the cheap half of the check below
    ensure_ray()
    check_reward_model(settings)
    algo = agent.build(settings, callbacks=callbacks, gpu=gpu)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        if checkpoint is not None:
            restore_checkpoint(algo, checkpoint)
            truncate_rows(run_dir, agent.env_steps(algo))
        steps_done = agent.env_steps(algo)
        write_config(run_dir, settings, resumed_from=checkpoint.name if checkpoint else None)
        log = RunLog(run_dir, note=settings.note)
        bar = _progress(settings.steps, steps_done, progress, agent.progress_label)
        best, last_eval = None, None
        try:
            while steps_done < settings.steps:
                start = time.perf_counter()
                result = algo.train()
                seconds = time.perf_counter() - start
                steps_done = agent.env_steps(algo)
                row = agent.iteration_row(algo, result, seconds, settings)
                if row.get("charts/gt_return_max") is not None:
                    best = max(best if best is not None else -math.inf, row["charts/gt_return_max"])
                iteration = algo.iteration
                if settings.eval_every and iteration % settings.eval_every == 0:
                    last_eval = agent.evaluate(algo, settings)
                    row.update(last_eval)
                log.write(row)
                if settings.checkpoint_every and iteration % settings.checkpoint_every == 0:
                    save_checkpoint(algo, run_dir, steps_done)
                if on_iteration is not None:
                    on_iteration(algo, row)
                bar.update(steps_done - bar.n)
                bar.set_postfix_str(_postfix(row))
            if settings.eval_episodes and (last_eval is None or last_eval["eval/env_steps"] != steps_done):
                last_eval = agent.evaluate(algo, settings)
                log.write({"iteration": algo.iteration, "env_steps": steps_done, **last_eval})
            if video_frames > 0:
                agent.evaluate(algo, settings, episodes=1, video=run_dir / "video.mp4",
                               video_frames=video_frames)
            save_checkpoint(algo, run_dir, steps_done)
        finally:
            bar.close()
            log.close()
        summary = {"env_steps": steps_done, "iterations": algo.iteration,
                   "best_training_gt_return": best, "note": settings.note,
                   "final_eval": last_eval, "checkpoint": str(latest_checkpoint(run_dir)),
                   **agent.summary_extras(algo)}
        write_json(run_dir / "summary.json", summary)
        return summary
    finally:
        algo.stop()


def _progress(total: int, initial: int, enabled: bool, label: str):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="step", unit_scale=True, dynamic_ncols=True,
                disable=not enabled, desc=label)


def _postfix(row: dict) -> str:
    parts = []
    for key, label in (("charts/gt_return_mean", "gt"), ("charts/text_return_mean", "text"),
                       ("eval/gt_return_mean", "eval"), ("charts/env_steps_per_s", "sps")):
        value = row.get(key)
        if value is not None:
            parts.append(f"{label}={value:.4g}")
    return " ".join(parts)
