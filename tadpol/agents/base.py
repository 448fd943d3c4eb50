"""The agent interface: what the training loop, `tadpol train`, `tadpol video` and the study ask
of an agent, so that none of them names one.

One object per agent, registered once (tadpol.agents.registry); its parts live in the agent's
own folder (tadpol/agents/rpo/, tadpol/agents/tdmpc/). The parts:

    name, label, description     `--agent NAME`, RunSettings.agent, a sweep's `agent:`
    presets, default_preset      name -> hyperparameter dataclass (to_dict / from_dict)
    settings(...)                a RunSettings from a preset, overrides and the run's inputs
    build(settings, ...)         the RLlib Algorithm (Ray up)
    env_steps(algo)              env steps sampled so far (what --steps counts)
    iteration_row(...)           one training iteration's metrics row (tadpol.agents.metrics)
    evaluate(algo, settings)     the deterministic evaluation's `eval/...` row
    summary_extras(algo)         the agent's own keys of summary.json
    video(run_dir, out, ...)     `tadpol video`
    policy(run_dir)              a trained run's deterministic policy (`tadpol score --policy`)

and what it can do beyond that (trains_on_gpu, records_video, draws_rewards): a flag asking for
more is refused in one line, never ignored.
"""

from __future__ import annotations

import abc
import dataclasses
from dataclasses import dataclass
from pathlib import Path

from tadpol.errors import TadpolError


@dataclass(frozen=True)
class SpeedBenchmark:
    """Where the agent's own speed (no rendering) is measured: a table of results/<profile>/`file`
    (written by benchmarks/), its row whose cells equal `match`; `label` names the row in the
    cost plan ("{device}" is that row's device)."""

    file: str
    match: dict
    label: str
    planning_columns: bool = False
    """evaluation costs an env step plus planning per agent step (its `env step ms` and
    `planning ms` columns); otherwise evaluation is costed at the training speed"""


class Agent(abc.ABC):
    """One agent, as the rest of the project sees it (module docstring)."""

    name: str
    """`--agent NAME`; written to RunSettings.agent (part of a run's identity)"""
    label: str
    """the agent in messages: RPO, PPO, TD-MPC"""
    description: str
    """one line for `tadpol train --help`"""
    default_preset: str
    progress_label: str = "train"
    """the progress bar's name"""
    trains_on_gpu: bool = False
    """build(gpu=True) puts its learner on a GPU"""
    records_video: bool = False
    """evaluate(video=PATH) writes the evaluation episode's frames (train's video_frames)"""
    draws_rewards: bool = False
    """video(with_reward=True) draws each frame's reward under it"""
    budget_advice: str = ""
    """what to change when budget_problem finds one"""

    # --- hyperparameters and settings -----------------------------------------------------------

    @property
    def presets(self) -> dict:
        """{preset name: hyperparameter dataclass}, as this agent trains them."""
        return {name: self.preset(name) for name in self.preset_names}

    @property
    @abc.abstractmethod
    def preset_names(self) -> tuple[str, ...]:
        ...

    @abc.abstractmethod
    def preset(self, name: str):
        """The named preset, or a one-line TadpolError listing the agent's presets."""

    def preset_with(self, name: str, overrides: dict | None = None):
        """The named preset with `overrides` (field -> value) over its fields, validated as a
        preset: what a run's `--hp` pairs and a sweep's `hyperparameters` make of it."""
        hp = self.preset(name)
        return type(hp).from_dict({**hp.to_dict(), **overrides}) if overrides else hp

    def hyperparameters(self, settings):
        """The settings' hyperparameters as the preset dataclass."""
        return type(self.preset(self.default_preset)).from_dict(settings.hyperparameters)

    def settings(self, *, env: str, reward: str, prompt: str | None, steps: int, seed: int = 0,
                 preset: str | None = None, overrides: dict | None = None, reward_spec=None,
                 shaping=None, render: dict | None = None, env_options: dict | None = None,
                 **kwargs):
        """A RunSettings (tadpol.agents.train) for this agent: the preset (the agent's default
        when None) with `overrides` applied as `hyperparameters`; the env options are `render`'s,
        then `env_options`', then what the reward needs (tadpol.agents.train.reward_env_options)
        and the agent itself (run_env_options). Takes RunSettings' own fields as keywords
        (use_service, eval_every, eval_episodes, checkpoint_every)."""
        from tadpol.agents.train import RunSettings, check_run_inputs, reward_env_options

        prompt, reward_spec, shaping = check_run_inputs(env, reward, steps, prompt, reward_spec,
                                                        shaping, kwargs)
        preset = self.default_preset if preset is None else preset
        hp = self.preset_with(preset, overrides)
        options = reward_env_options({**(render or {}), **(env_options or {})}, reward_spec)
        options = self.run_env_options(env, hp, options)
        return RunSettings(env=env, reward=reward, prompt=prompt, steps=int(steps), seed=int(seed),
                           agent=self.name, preset=preset, hyperparameters=hp.to_dict(),
                           reward_spec=reward_spec.to_dict() if reward_spec is not None else None,
                           shaping=dataclasses.asdict(shaping), env_options=options, **kwargs)

    def run_env_options(self, env: str, hp, options: dict) -> dict:
        """The env options with what the agent itself adds (none by default)."""
        return options

    def budget_problem(self, settings) -> str | None:
        """One line saying that the budget trains nothing, or None."""
        return None

    # --- training ----------------------------------------------------------------------------------

    def check_run_options(self, gpu: bool = False, video_frames: int = 0) -> None:
        """Refuse, in one line, a training option this agent does not have."""
        if gpu and not self.trains_on_gpu:
            raise TadpolError(f"the {self.label} agent trains on the CPU only; leave out the GPU option")
        if video_frames and not self.records_video:
            raise TadpolError(f"the {self.label} agent's evaluation records no video during training; "
                              "use `tadpol video` on the finished run")

    def prepare_process(self, settings) -> None:
        """Set up the training process before Ray starts (nothing by default)."""
        return None

    @abc.abstractmethod
    def build(self, settings, callbacks=None, gpu: bool = False):
        """The RLlib Algorithm for `settings` (Ray must be up); `callbacks` replaces the relabeller
        (a list whose last item should be the relabel_callback; tests put recorders before it)."""

    @abc.abstractmethod
    def env_steps(self, algo) -> int:
        """Env steps the algorithm has sampled (what RunSettings.steps counts)."""

    @abc.abstractmethod
    def iteration_row(self, algo, result: dict, seconds: float, settings) -> dict:
        """The metrics row of the iteration `algo.train()` just returned `result` for."""

    @abc.abstractmethod
    def evaluate(self, algo, settings, episodes: int | None = None, video: Path | None = None,
                 video_frames: int = 500) -> dict:
        """The deterministic evaluation's row (`eval/...`, with `eval/env_steps`)."""

    def summary_extras(self, algo) -> dict:
        """The agent's own keys of summary.json (none by default)."""
        return {}

    def report_line(self, summary: dict, out) -> str:
        """`tadpol train`'s last line: what was trained, where, and how well."""
        final = summary.get("final_eval") or {}
        note = summary.get("note")
        return (f"trained {summary['env_steps']} env steps ({self.counts_text(summary)}) into {out}; "
                f"eval gt return {final.get('eval/gt_return_mean')}{self.eval_text(final)}, best "
                f"training episode {summary['best_training_gt_return']}" + (f"  [{note}]" if note else ""))

    def counts_text(self, summary: dict) -> str:
        return f"{summary['iterations']} iterations"

    def eval_text(self, final_eval: dict) -> str:
        """The agent's further evaluation numbers for report_line (none by default)."""
        return ""

    # --- after training ------------------------------------------------------------------------------

    def check_video_options(self, run_dir, with_reward: bool = False) -> None:
        """Refuse, in one line, a `tadpol video` option this agent does not have."""
        if with_reward and not self.draws_rewards:
            raise TadpolError(f"--with-reward: {run_dir} is a {self.label} run, whose video draws no "
                              "per-frame rewards; leave the flag out")

    @abc.abstractmethod
    def video(self, run_dir: Path, out: Path, steps: int = 1000, seed: int = 0, fps: int = 30,
              size=None, with_reward: bool = False) -> dict:
        """Render the run's newest checkpoint (deterministic) to `out`; returns {frames, episodes,
        gt_returns, note}."""

    @abc.abstractmethod
    def policy(self, run_dir: Path):
        """A context manager yielding (settings, act) for the run's newest checkpoint, act(obs) ->
        action deterministic."""

    # --- the cost plan -------------------------------------------------------------------------------

    @abc.abstractmethod
    def speed_benchmark(self, settings) -> SpeedBenchmark:
        """Where the agent's speed for these settings is measured (study/cost.py)."""

    def sampling_runners(self, settings) -> int:
        """Env runners that sample side by side in one iteration."""
        return 1

    def __repr__(self) -> str:
        return f"<agent {self.name}>"
