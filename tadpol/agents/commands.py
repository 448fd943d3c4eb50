"""`tadpol train` and `tadpol video`, and the shaping flags.

The reward flags come from tadpol.rewards.commands and the render flags from
tadpol.envs.commands, so `tadpol score`, `tadpol render` and `tadpol train` spell them alike.
The agents, their presets and what each can do come from tadpol.agents.registry: `--agent NAME`
picks one, `--preset` one of its presets (its default when left out: cleanrl for rpo/ppo, every
value in tadpol.agents.rpo.presets.RPOPreset; small for tdmpc), each value overridable with
`--hp NAME=VALUE` (names and types checked against the agent's preset dataclass). A flag the agent
does not take is refused in one line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from tadpol.errors import TadpolError

# --- shaping flags ----------------------------------------------------------------------------------

def add_shaping_flags(parser: argparse.ArgumentParser) -> None:
    """The shaping terms (tadpol.rewards.ShapingSpec), all off by default as in the paper."""
    from tadpol.fields import add_field_flag
    from tadpol.rewards.shaping import ShapingSpec

    group = parser.add_argument_group("reward shaping")
    for name, flag in SHAPING_FLAGS.items():
        add_field_flag(group, ShapingSpec, name, flag)


# ShapingSpec's fields and their flags (the variance penalty's named as such on the command line).
SHAPING_FLAGS = {"c1": "--variance-c1", "c2": "--variance-c2", "variance_warmup": "--variance-warmup",
                 "velocity_weight": "--velocity-weight"}


def shaping_from_args(args):
    from tadpol.rewards.shaping import ShapingSpec

    return ShapingSpec(**{name: getattr(args, name) for name in SHAPING_FLAGS})


def parse_hyperparameters(pairs: list[str], defaults) -> dict:
    """`--hp NAME=VALUE` pairs -> overrides of the preset dataclass `defaults` (an instance: the
    agent's preset), each typed like its field's default: true/false for a bool, a comma- or
    space-separated list for a tuple, 1e5 accepted for a whole int."""
    fields = [f.name for f in dataclasses.fields(defaults)]
    out = {}
    for pair in pairs:
        name, sep, text = pair.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or name not in fields:
            raise TadpolError(f"--hp {pair!r}: give NAME=VALUE with NAME one of {', '.join(fields)}")
        default = getattr(defaults, name)
        try:
            out[name] = _typed_like(default, text.strip())
        except ValueError:
            raise TadpolError(f"--hp {pair!r}: {name} takes a {type(default).__name__}") from None
    return out


def _typed_like(default, text: str):
    if isinstance(default, bool):
        if text.lower() not in ("true", "false", "1", "0"):
            raise ValueError(text)
        return text.lower() in ("true", "1")
    if isinstance(default, tuple):
        return tuple(int(v) for v in text.replace(",", " ").split())
    if isinstance(default, int):
        number = float(text)
        if not number.is_integer():
            raise ValueError(text)
        return int(number)
    return type(default)(text)


# --- registration -------------------------------------------------------------------------------------

def register(subparsers) -> None:
    from tadpol.agents.registry import AGENTS
    from tadpol.agents.train import RunSettings
    from tadpol.envs.commands import add_render_flags
    from tadpol.fields import add_field_flag, describe_fields
    from tadpol.rewards.commands import add_reward_flags
    from tadpol.rewards.kinds import NON_TEXT_REWARDS
    from tadpol.rewards.spec import FAMILIES

    train = subparsers.add_parser(
        "train", help="train a policy from a text prompt (or the env reward) with an RLlib agent",
        description="Train an agent (RPO/PPO with CleanRL's hyperparameters, or TD-MPC, on RLlib) on "
        "ENV, rewarded by a "
        "text prompt scored on rendered frames (--reward tadpol|clip|stub) or by the env's own "
        "reward (--reward gt), or by the shaping terms alone (--reward none --velocity-weight 1: "
        "the paper's speed-only baseline), or by 1 per step (--reward constant: survival alone). "
        "Writes config.json, metrics.jsonl, TensorBoard events and checkpoints to --out.",
        epilog="\n\n".join(
            f"--agent {name}, preset {agent.default_preset} (every field is an --hp NAME=VALUE):\n"
            + "\n".join(f"  {line}" for line in describe_fields(agent.preset(agent.default_preset)))
            for name, agent in AGENTS.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    train.add_argument("--env", required=True, help="env name (see `tadpol envs`)")
    train.add_argument("--prompt", default=None,
                       help="text prompt (required unless --reward gt, none or constant)")
    train.add_argument("--steps", type=int, required=True, help="total env steps")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--out", type=Path, required=True, help="run folder")
    train.add_argument("--agent", default="rpo",
                       help="; ".join(f"{name}: {agent.description}" for name, agent in AGENTS.items())
                       + " (default rpo)")
    train.add_argument("--preset", default=None,
                       help="the agent's hyperparameter preset: " + "; ".join(
                           f"{', '.join(agent.preset_names)} ({name}, default {agent.default_preset})"
                           for name, agent in AGENTS.items()))
    train.add_argument("--hp", action="append", default=[], metavar="NAME=VALUE",
                       help="override one preset hyperparameter, e.g. rpo_alpha=0.01; repeatable")
    train.add_argument("--resume", action="store_true",
                       help="continue the run in --out from its newest checkpoint")
    for name in ("eval_every", "eval_episodes", "checkpoint_every"):
        add_field_flag(train, RunSettings, name)
    where = train.add_mutually_exclusive_group()
    where.add_argument("--service", dest="use_service", action="store_true", default=True,
                       help="score through the shared Ray reward service (default)")
    where.add_argument("--in-process", dest="use_service", action="store_false",
                       help="score in the training process instead")
    train.add_argument("--env-option", action="append", default=[], metavar="KEY=VALUE",
                       help="an env option passed to tadpol.envs.make, e.g. version=v4 or "
                       "max_episode_steps=500 (VALUE is JSON when it parses); repeatable")
    train.add_argument("--no-progress", dest="progress", action="store_false",
                       help="no progress bar")
    add_reward_flags(train, families=(*NON_TEXT_REWARDS, *FAMILIES))
    add_render_flags(train)
    add_shaping_flags(train)
    train.set_defaults(run=run_train, size="64")

    video = subparsers.add_parser(
        "video", help="render a trained policy (deterministic) to an mp4",
        description="Roll out the newest checkpoint of RUN_DIR with the deterministic policy and "
        "write the rendered frames; --with-reward draws each frame's reward under it.")
    video.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    video.add_argument("--out", type=Path, required=True, help="output .mp4 or .gif")
    video.add_argument("--steps", type=int, default=1000, help="frames to render (default 1000)")
    video.add_argument("--seed", type=int, default=0)
    video.add_argument("--fps", type=int, default=30)
    video.add_argument("--size", default=None, help="frame size (default: the run's)")
    video.add_argument("--with-reward", action="store_true",
                       help="draw the run's reward (text reward, or gt) under each frame")
    video.set_defaults(run=run_video)


# --- tadpol train -------------------------------------------------------------------------------------

def reward_spec_of_args(args):
    """The run's RewardSpec from the train flags (None for --reward gt / none / constant),
    whatever the agent."""
    from tadpol.errors import choices_error
    from tadpol.rewards.commands import reward_spec_from_args
    from tadpol.rewards.kinds import NON_TEXT_REWARDS
    from tadpol.rewards.spec import FAMILIES

    if args.reward not in NON_TEXT_REWARDS and args.reward not in FAMILIES:
        raise choices_error("reward", args.reward, (*NON_TEXT_REWARDS, *FAMILIES))
    if args.reward in NON_TEXT_REWARDS:
        if getattr(args, "reward_preset", None) is not None:
            raise TadpolError(f"--reward-preset names a TADPol reward's form; the {args.reward!r} "
                              "reward has none (give --reward tadpol)")
        return None
    if not args.prompt or not args.prompt.strip():
        raise TadpolError(f"--prompt is required for the {args.reward!r} reward "
                          f"(only --reward {', '.join(NON_TEXT_REWARDS)} train without one)")
    return reward_spec_from_args(args, args.prompt, args.seed)


def settings_from_args(args):
    """The RunSettings of `tadpol train`'s flags, resolved by the `--agent`'s Agent.settings."""
    from tadpol.agents.registry import agent_named
    from tadpol.envs.commands import render_options

    agent = agent_named(args.agent)
    spec = reward_spec_of_args(args)
    return agent.settings(
        env=args.env, reward=args.reward, prompt=args.prompt, steps=args.steps, seed=args.seed,
        preset=args.preset, overrides=parse_hyperparameters(args.hp, agent.preset(agent.default_preset)),
        reward_spec=spec, shaping=shaping_from_args(args), render=render_options(args),
        env_options=env_options_from_args(args), use_service=args.use_service,
        eval_every=args.eval_every, eval_episodes=args.eval_episodes,
        checkpoint_every=args.checkpoint_every)


def env_options_from_args(args) -> dict:
    """--env-option pairs, checked against what the env accepts (Gym tasks here; the dog's
    options are checked when its env is built)."""
    from tadpol.envs import entry
    from tadpol.rewards.commands import parse_key_values

    options = parse_key_values(args.env_option, "--env-option")
    if "render" in options:
        raise TadpolError("--env-option render=... is not yours to set: text rewards render, gt does not")
    if options and entry(args.env).suite == "gymnasium":
        from tadpol.envs.base import split_options
        from tadpol.envs.gym_mujoco import GYM_OPTION_KEYS

        split_options(args.env, options, GYM_OPTION_KEYS)
    return options


def run_train(args) -> int:
    from tadpol.agents.registry import agent_named
    from tadpol.agents.train import check_run_dir, train

    settings = settings_from_args(args)
    agent = agent_named(settings.agent)
    # Refuse a bad --out before Ray starts (train() checks again, that is cheap).
    check_run_dir(args.out, settings, args.resume)
    if settings.note:
        print(f"NOTE: {settings.note}")
    problem = agent.budget_problem(settings)
    if problem:  # allowed (a smoke run), but said: the policy it saves learned nothing
        print(f"WARNING: {problem}: nothing is learned; {agent.budget_advice}")
    summary = train(settings, args.out, resume=args.resume, progress=args.progress)
    print(agent.report_line(summary, args.out))
    return 0


# --- tadpol video -------------------------------------------------------------------------------------

def run_video(args) -> int:
    from tadpol.agents.registry import agent_named
    from tadpol.agents.train import read_settings

    if args.steps <= 0:
        raise TadpolError(f"--steps must be positive, got {args.steps}")
    if args.out.suffix.lower() not in (".mp4", ".gif"):
        raise TadpolError(f"--out {args.out} must end in .mp4 or .gif")
    agent = agent_named(read_settings(args.run_dir).agent)
    agent.check_video_options(args.run_dir, with_reward=args.with_reward)
    info = agent.video(args.run_dir, args.out, steps=args.steps, seed=args.seed, fps=args.fps,
                       size=args.size, with_reward=args.with_reward)
    print(f"wrote {args.out} ({info['frames']} frames, {info['episodes']} episode(s), "
          f"gt return {json.dumps(info['gt_returns'])})" + (f"  [{info['note']}]" if info["note"] else ""))
    return 0
