"""`tadpol score` and `tadpol models`, and the reward flags every command shares.

`add_reward_flags` / `reward_spec_from_args` are the one place the reward options become flags,
so `tadpol score` and `tadpol train` spell and mean them the same way.

Families that score frames (tadpol, clip, stub, vid-tadpol, liv) take INPUT or a rollout. The
text2reward family scores the env's state (`spec.input_kind == "state"`): only a rollout has one;
`rollout_frames(args, with_states=True)` also returns the per-step state dicts
(`tadpol.rewards.text2reward.read_state`), and the rewards come from
`build(spec).score_states(states, episode_ids, steps)`, in-process (the function is cheap Python
run in a sandbox; `--service` does not apply). `reward_spec_from_args` fills text2reward's `env`
option from `args.env` (train has it too) and `code_file` from `--reward-code FILE`.
Vid-TADPol windows each episode's frames within one call, so give it whole fragments/episodes.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tadpol.errors import TadpolError

INPUT_VIDEO_SUFFIXES = (".mp4", ".gif", ".avi", ".mov", ".webm")
INPUT_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


# --- flags shared with `tadpol train` ------------------------------------------------------------

# The RewardSpec fields a reward preset sets: their flags default to None, so that only the ones
# given override the preset (`reward_spec_from_args`).
PRESET_FIELDS = ("noise_level", "noise_level_range", "schedule", "contrastive")


def add_reward_flags(parser: argparse.ArgumentParser, families=None) -> None:
    from tadpol.rewards.spec import FAMILIES

    group = parser.add_argument_group("reward")
    group.add_argument("--reward", default="tadpol", metavar="FAMILY",
                       help=f"reward family: {', '.join(families or FAMILIES)} (default tadpol)")
    # Every flag below that is a RewardSpec field takes its help (and, unless a reward preset may
    # set it, its default) from the field itself (`tadpol.fields`).
    from tadpol.fields import add_field_flag, field_help
    from tadpol.rewards.presets import PRESETS
    from tadpol.rewards.spec import RewardSpec

    add_field_flag(group, RewardSpec, "profile", metavar="PROFILE")
    add_field_flag(group, RewardSpec, "model", type=str)
    group.add_argument("--reward-preset", default=None, metavar="PRESET",
                       help=f"a TADPol reward as one source gives it: {', '.join(PRESETS)} "
                       "(paper: one frame, exp(-kappa mse), t 450, per-episode noise; authors: the "
                       "authors' released code, t drawn per episode in [400, 500), per-frame noise, "
                       "their contrastive form). Flags given beside it override its fields")
    # Their help still shows RewardSpec's default, which applies where no preset is given.
    extra = {"noise_level_range": dict(type=int, nargs=2, metavar=("LOW", "HIGH")),
             "contrastive": dict(action="store_true", help=field_help(RewardSpec, "contrastive", default=False))}
    for name in PRESET_FIELDS:
        add_field_flag(group, RewardSpec, name, default=None, **extra.get(name, {}))
    add_field_flag(group, RewardSpec, "kappa", type=float)
    add_field_flag(group, RewardSpec, "resolution", type=int)
    add_field_flag(group, RewardSpec, "dtype")
    add_field_flag(group, RewardSpec, "device")
    group.add_argument("--reward-option", action="append", default=[], metavar="KEY=VALUE",
                       help="a family option, e.g. alpha=0.5 or baseline_prompts='[\"a dog\"]' "
                       "(VALUE is JSON when it parses as JSON); repeatable")
    group.add_argument("--reward-code", type=Path, default=None, metavar="FILE",
                       help="text2reward: score with this generated reward function (run in the "
                       "sandbox; refused, with the rule, when it breaks one). Default: the "
                       "checked-in one for the env and prompt")


def parse_key_values(pairs: list[str], what: str) -> dict:
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise TadpolError(f"{what} {pair!r} is not KEY=VALUE")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def reward_spec_from_args(args, prompt: str, seed: int):
    """The RewardSpec the flags describe, for one prompt and one noise seed."""
    from tadpol.rewards.spec import RewardSpec

    options = parse_key_values(args.reward_option, "reward option")
    code = getattr(args, "reward_code", None)
    if code is not None and args.reward != "text2reward":
        raise TadpolError(f"--reward-code is a text2reward option; the {args.reward!r} reward has none")
    if args.reward == "text2reward":
        # The function reads the env's state: its description comes from the command's --env.
        if getattr(args, "env", None) and "env" not in options:
            options["env"] = args.env
        if code is not None:
            options["code_file"] = str(Path(code).expanduser().resolve())
    from tadpol.rewards.pocket import resolve_model
    from tadpol.rewards.presets import with_preset

    given = {name: getattr(args, name) for name in PRESET_FIELDS if getattr(args, name, None) is not None}
    if "noise_level_range" in given:
        given["noise_level_range"] = tuple(given["noise_level_range"])
    fields = with_preset(getattr(args, "reward_preset", None), args.reward, {**given, "options": options})
    return RewardSpec(
        family=args.reward, prompt=prompt, model=resolve_model(args.model, getattr(args, "env", None)),
        kappa=args.kappa, resolution=args.resolution, dtype=args.dtype, device=args.device, seed=seed,
        profile=args.profile, **fields,
    )


# --- tadpol score --------------------------------------------------------------------------------

def register(subparsers) -> None:
    from tadpol.envs.commands import add_render_flags

    score = subparsers.add_parser(
        "score", help="score frames (a video, a folder of PNGs, or an env rollout) with a reward",
        description="Score every frame of INPUT (an mp4, a folder of PNGs) or of a rollout "
        "(--env NAME --steps N) against one or more prompts; writes one csv row per frame and "
        "prompt (column `reward`), and with --plot the reward landscape over the trajectory.")
    score.add_argument("input", nargs="?", metavar="INPUT", help="an mp4 or a folder of PNGs")
    score.add_argument("--prompt", action="append", default=[],
                       help="text prompt; repeat to compare prompts side by side")
    score.add_argument("--out", required=True, type=Path, help="output csv")
    score.add_argument("--plot", type=Path, default=None, help="also plot the rewards to a PNG")
    score.add_argument("--seed", type=int, default=0,
                       help="fixes the rollout and (unless --noise-seed) the source noise")
    score.add_argument("--noise-seed", type=int, action="append", default=None,
                       help="source-noise seed; repeat to compare noise draws side by side")
    score.add_argument("--env", default=None, help="score a rollout of this env instead of INPUT")
    score.add_argument("--steps", type=int, default=0, help="rollout length with --env")
    score.add_argument("--policy", type=Path, default=None, metavar="RUN_DIR",
                       help="roll out this trained run's policy (deterministic) instead of "
                       "random actions; its env is the default --env")
    score.add_argument("--service", action="store_true",
                       help="score through the shared Ray reward service instead of in-process")
    add_reward_flags(score)
    add_render_flags(score)
    score.set_defaults(run=run_score, size="64")

    models = subparsers.add_parser("models", help="write reward models (tiny test models, ...)")
    from tadpol.cli import Parser

    which = models.add_subparsers(dest="which", metavar="WHICH", parser_class=Parser)
    tiny = which.add_parser("tiny", help="write the tiny real-architecture test models")
    tiny.add_argument("--out", required=True, type=Path, help="folder to write them under")
    tiny.add_argument("--seed", type=int, default=0)
    tiny.add_argument("--overwrite", action="store_true")
    tiny.set_defaults(run=run_models_tiny)
    stand_ins = which.add_parser(
        "stand-ins", help="write stand-ins for the paper profile's models (tiny models at the paper's "
                          "ids) into a hub cache, to rehearse the paper profile: HF_HUB_CACHE=DIR")
    stand_ins.add_argument("--hub-cache", required=True, type=Path,
                           help="the hub cache folder to write them into (HF_HUB_CACHE)")
    stand_ins.add_argument("--seed", type=int, default=0)
    stand_ins.add_argument("--overwrite", action="store_true")
    stand_ins.set_defaults(run=run_models_stand_ins)

    from tadpol.rewards.pocket.captions import RULES
    from tadpol.rewards.pocket.model import VARIANTS
    from tadpol.rewards.pocket.train import PocketRecipe

    d = PocketRecipe()
    pocket = which.add_parser(
        "pocket", help="train a pocket diffusion reward model on this env's rendered frames",
        description="Collect captioned frames of ENV, train a small diffusers UNet on them and save it "
        "with a model card (default: the committed folder models/pocket/ENV-VARIANT). Score with it "
        "through TADPol: --reward tadpol --model DIR.")
    pocket.add_argument("--env", required=True, choices=sorted(RULES))
    pocket.add_argument("--variant", default=d.variant, choices=list(VARIANTS),
                        help="frame: one frame; pair: frame t - gap beside frame t (shows velocity)")
    pocket.add_argument("--out", type=Path, default=None, help="model folder (default: models/pocket/ENV-VARIANT)")
    pocket.add_argument("--budget-s", type=float, default=d.budget_s,
                        help="most training seconds (collection not counted): stops a slow run early")
    pocket.add_argument("--frames", type=int, default=d.n_frames, help="training frames to collect")
    pocket.add_argument("--max-steps", type=int, default=d.max_steps,
                        help="training steps, over which the learning rate's cosine runs")
    pocket.add_argument("--frame-gap", type=int, default=d.frame_gap)
    pocket.add_argument("--resolution", type=int, default=d.resolution,
                        help="model pixels per side (frames are rendered at it)")
    pocket.add_argument("--camera", default=d.camera,
                        help="env view to render from (runs scored by the model render from it too)")
    pocket.add_argument("--validation-frames", type=int, default=d.validation_frames,
                        help="frames from validation seeds; the weights kept are the checkpoint with the best "
                        "validation score on them (0: the last step's)")
    pocket.add_argument("--validate-every", type=int, default=d.validate_every,
                        help="training steps between validations")
    pocket.add_argument("--selection", default=d.selection,
                        help="validation score the kept weights maximise: 'accuracy' (caption accuracy) or "
                        "'accuracy+measures' (its mean with the contrastive reward's rank correlations with the "
                        "rules' measures)")
    pocket.add_argument("--ema-decay", type=float, default=d.ema_decay,
                        help="the weights validated and saved are this exponential moving average of the "
                        "trained ones (0: the trained weights themselves)")
    pocket.add_argument("--seed", type=int, default=d.seed)
    pocket.add_argument("--workers", type=int, default=1, help="collection processes")
    pocket.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    pocket.add_argument("--overwrite", action="store_true")
    pocket.set_defaults(run=run_models_pocket)


def read_input_frames(path: Path) -> np.ndarray:
    """uint8 [T, H, W, 3] from an mp4/gif or a folder of images (sorted by name)."""
    import imageio.v2 as imageio

    if not path.exists():
        raise TadpolError(f"input {path} does not exist")
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in INPUT_IMAGE_SUFFIXES)
        if not files:
            raise TadpolError(f"input folder {path} holds no {'/'.join(INPUT_IMAGE_SUFFIXES)} files")
        frames = [_decoded(imageio.imread, p, "image") for p in files]
    elif path.suffix.lower() in INPUT_VIDEO_SUFFIXES:
        frames = list(_decoded(lambda p: imageio.mimread(p, memtest=False), path, "video"))
        if not frames:
            raise TadpolError(f"input {path} is a video with no frames")
    else:
        raise TadpolError(f"input {path} is neither a video ({', '.join(INPUT_VIDEO_SUFFIXES)}) "
                          "nor a folder of images")
    frames = [f[..., :3] if f.ndim == 3 else np.repeat(f[..., None], 3, axis=-1) for f in frames]
    shapes = {f.shape for f in frames}
    if len(shapes) > 1:
        raise TadpolError(f"input frames differ in size ({sorted(shapes)[:2]}...); give one size")
    return np.stack(frames).astype(np.uint8)


def _decoded(read, path: Path, what: str):
    """read(path), or one line saying the file is not a readable image/video (the decoders'
    own errors are pages long: ffmpeg's banner and a traceback)."""
    try:
        return read(path)
    except Exception as error:  # noqa: BLE001 - PIL, imageio and ffmpeg raise many types
        raise TadpolError(f"input {path} is not a readable {what} "
                          f"({type(error).__name__}); give an {'/'.join(INPUT_VIDEO_SUFFIXES)} "
                          f"video or a folder of {'/'.join(INPUT_IMAGE_SUFFIXES)} images") from None


def rollout_frames(args, with_states: bool = False, specs=()):
    """A rollout of --env: random actions, or with --policy RUN_DIR that run's trained policy
    (deterministic), rendered from the view the reward `specs` need (see with_model_view).
    Returns frames o_{t+1}, episode ids, steps and per-step metrics; with with_states also the
    per-step state dicts text2reward scores (a fifth list)."""
    import contextlib

    from tadpol.envs import make
    from tadpol.envs.commands import render_options

    if args.steps <= 0:
        raise TadpolError(f"--steps must be positive with --env, got {args.steps}")
    from tadpol.rewards.pocket import with_model_view

    # A caller replaying a trial passes its env options (e.g. the task version it trained on).
    env_options = dict(getattr(args, "env_options", None) or {})
    env = make(args.env, **with_model_view(render_options(args), specs), **env_options, render=True)
    rng = np.random.default_rng(args.seed)
    frames, episode_ids, steps, extra, states = [], [], [], [], []
    if args.policy is not None:
        from tadpol.agents.policy import trained_policy

        policy = trained_policy(args.policy)
    else:
        policy = contextlib.nullcontext((None, None))
    with contextlib.closing(env), policy as (_, act):
        obs, _ = env.reset(seed=args.seed)
        episode, t = 0, 0
        for _ in range(args.steps):
            if act is not None:
                action = act(obs)
            else:
                action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
            obs, reward, terminated, truncated, info = env.step(action)
            frames.append(info["frame"])
            episode_ids.append(episode)
            steps.append(t)
            extra.append({"gt_reward": reward, "x_position": info["x_position"],
                          "x_velocity": info["x_velocity"]})
            if with_states:
                from tadpol.rewards.text2reward.descriptions import read_state
                states.append(read_state(env, info, action))
            t += 1
            if terminated or truncated:
                obs, _ = env.reset()
                episode, t = episode + 1, 0
    if with_states:
        return np.stack(frames), np.array(episode_ids), np.array(steps), extra, states
    return np.stack(frames), np.array(episode_ids), np.array(steps), extra


def run_score(args) -> int:
    """`tadpol score`: check the command line, build the reward specs, get the frames, score them,
    write the table, print its summary."""
    check_score_args(args)
    specs = score_specs(args)
    state_based = specs[0][2].input_kind == "state"
    scored = frames_to_score(args, specs, state_based)
    table = score_table(args, specs, state_based, scored)
    note = write_scores(args, table, specs[0][2], scored.source)
    print_score_summary(args, table, specs[0][2], state_based, scored, note)
    return 0


def check_score_args(args) -> None:
    """Refuse an inconsistent command line before anything is built; with --policy, take --env from
    the run's settings."""
    if not args.prompt:
        raise TadpolError("give at least one --prompt")
    if args.policy is not None:
        from tadpol.agents.train import read_settings

        if args.input is not None:
            raise TadpolError("--policy rolls out a trained policy; it takes --steps N, not INPUT")
        run_env = read_settings(args.policy).env
        if args.env is not None and args.env != run_env:
            raise TadpolError(f"--policy {args.policy} was trained on {run_env}, not {args.env}")
        args.env = run_env
    if (args.env is None) == (args.input is None):
        raise TadpolError("give either INPUT (an mp4 or a folder of PNGs) or --env NAME --steps N")
    if args.out.suffix.lower() != ".csv":
        raise TadpolError(f"--out {args.out} must end in .csv")
    if args.plot is not None and args.plot.suffix.lower() != ".png":
        raise TadpolError(f"--plot {args.plot} must end in .png")


def score_specs(args) -> list[tuple]:
    """(prompt, noise seed, reward spec) for every prompt and noise seed, each built (and so
    validated) before any frame is rendered or scored."""
    noise_seeds = args.noise_seed or [args.seed]
    specs = [(p, s, reward_spec_from_args(args, p, s)) for p in args.prompt for s in noise_seeds]
    if specs[0][2].input_kind == "state" and args.env is None:
        raise TadpolError(f"the {args.reward} reward scores the env's state, which a video or image folder "
                          "does not have; score a rollout with --env NAME --steps N")
    return specs


@dataclass
class ScoreInput:
    """What is scored: frames (or, for a state-based reward, states) with their place in the episodes."""

    frames: np.ndarray
    episode_ids: np.ndarray
    steps: np.ndarray
    extra: list[dict]          # per-row columns beside the reward (a rollout's metrics)
    states: list | None        # per-step state dicts (state-based rewards only)
    source: str                # where the frames came from, in words


def frames_to_score(args, specs, state_based: bool) -> ScoreInput:
    """A rollout of --env (rendered from the view the specs need), or the frames of INPUT."""
    if args.env is None:
        frames = read_input_frames(Path(args.input))
        return ScoreInput(frames=frames, episode_ids=np.zeros(len(frames), np.int64), steps=np.arange(len(frames)),
                          extra=[{} for _ in frames], states=None, source=str(args.input))
    states = None
    if state_based:
        frames, episode_ids, steps, extra, states = rollout_frames(args, with_states=True)
    else:
        frames, episode_ids, steps, extra = rollout_frames(args, specs=[s for _, _, s in specs])
    actor = f"the policy of {args.policy}" if args.policy else "random actions"
    return ScoreInput(frames=frames, episode_ids=episode_ids, steps=steps, extra=extra, states=states,
                      source=f"env {args.env}, {actor}, seed {args.seed}")


def score_table(args, specs, state_based: bool, scored: ScoreInput):
    """One row per frame and (prompt, noise seed): its reward, the noise level drawn for its episode
    where the spec draws one, and the frame's extra columns."""
    import pandas as pd

    from tadpol.service import RewardClient

    if args.service and not state_based:  # a state-based reward is cheap Python: always in-process
        from tadpol.cluster import init_ray

        init_ray(include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    from tadpol.rewards.noise import noise_levels

    episode_ids, steps = scored.episode_ids, scored.steps
    rows = []
    for prompt, noise_seed, spec in specs:
        # A level drawn per episode is part of what each row was scored with.
        levels = noise_levels(spec, episode_ids) if spec.noise_level_range is not None else None
        if state_based:
            from tadpol.rewards import build

            rewards = build(spec).score_states(scored.states, episode_ids, steps)
        else:
            rewards = RewardClient(spec, use_service=args.service).score(scored.frames, episode_ids, steps)
        for i, reward in enumerate(rewards):
            rows.append({"frame": i, "episode_id": int(episode_ids[i]), "step": int(steps[i]),
                         "prompt": prompt, "noise_seed": noise_seed, "reward": float(reward),
                         **({"noise_level": int(levels[i])} if levels is not None else {}),
                         **scored.extra[i]})
    return pd.DataFrame(rows)


def write_scores(args, table, spec, source: str) -> str | None:
    """The csv (a header row, then rows; a stand-in's note as a plain column, so the csv alone says
    it), what made it in <out>.json beside it, and --plot's figure. Returns the stand-in note."""
    from tadpol.io import atomic_path, write_json
    from tadpol.rewards.profiles import stand_in_note

    note = stand_in_note(spec)
    spec_summary = spec.to_dict()
    spec_summary.pop("prompt"), spec_summary.pop("seed")
    if note:
        table["note"] = note
    with atomic_path(args.out) as tmp:
        table.to_csv(tmp, index=False)
    write_json(Path(args.out).with_suffix(".json"),
               {"source": source, "reward": spec_summary, "note": note, "csv": Path(args.out).name})
    if args.plot is not None:
        from tadpol.rewards.plots import plot_reward_landscape

        plot_reward_landscape(table, args.plot, title=f"{args.reward} reward, {source}", note=note)
    return note


def print_score_summary(args, table, spec, state_based: bool, scored: ScoreInput, note: str | None) -> None:
    """Each (prompt, noise seed)'s reward statistics, TADPol's kappa line, and what was written."""
    summary = table.groupby(["prompt", "noise_seed"])["reward"].agg(["mean", "std", "min", "max"])
    print(summary.to_string(float_format=lambda v: f"{v:.4g}"))
    if spec.family == "tadpol" and not state_based:
        print(kappa_line(spec, scored.frames, scored.episode_ids, scored.steps))
    print(f"wrote {args.out} ({len(table)} rows){' and ' + str(args.plot) if args.plot else ''}"
          + (f"  [{note}]" if note else ""))


def kappa_line(spec, frames, episode_ids, steps) -> str:
    """The median per-frame denoising error of these frames under `spec` and the kappa it implies
    (kappa_for_typical_mse: the reward exp(-kappa mse) is most sensitive at 1/mse), beside the
    kappa the spec scores with: how a kappa is calibrated on real frames."""
    from tadpol.rewards import build
    from tadpol.rewards.tadpol_reward import kappa_for_typical_mse

    model = build(spec)
    median = float(np.median(model.errors(frames, episode_ids, steps).mse_cond))
    source = "the spec's" if spec.kappa is not None else "the model's default"
    t = (f"t drawn per episode from [{spec.noise_level_range[0]}, {spec.noise_level_range[1]})"
         if spec.noise_level_range is not None else f"t={spec.noise_level}")
    return (f"median per-frame denoising error (prompt {spec.prompt!r}, {t}): "
            f"{median:.4g}; kappa_for_typical_mse = {kappa_for_typical_mse(median):.3g} "
            f"(this run's kappa: {model.kappa:g}, {source})")


def run_models_pocket(args) -> int:
    from tadpol.rewards.pocket import committed_path
    from tadpol.rewards.pocket.captions import rules_for
    from tadpol.rewards.pocket.train import PocketRecipe, make_pocket

    recipe = PocketRecipe(env=args.env, variant=args.variant, budget_s=args.budget_s, n_frames=args.frames,
                          max_steps=args.max_steps, frame_gap=args.frame_gap, resolution=args.resolution,
                          seed=args.seed,
                          camera=args.camera, validation_frames=args.validation_frames,
                          validate_every=args.validate_every, selection=args.selection, ema_decay=args.ema_decay,
                          workers=args.workers,
                          threads=args.threads)
    print(f"caption rules for {args.env} (first match wins):")
    for line in rules_for(args.env).describe():
        print(f"  {line}")
    out = make_pocket(recipe, args.out or committed_path(args.env, args.variant), overwrite=args.overwrite)
    print(f"model card: {out / 'README.md'}")
    return 0


def run_models_tiny(args) -> int:
    from tadpol.rewards.tiny import write_tiny_models

    written = write_tiny_models(args.out, seed=args.seed, overwrite=args.overwrite)
    for name, path in written.items():
        print(f"{name}: {path}")
    return 0


def run_models_stand_ins(args) -> int:
    from tadpol.rewards.stand_ins import write_stand_in_cache

    for model, snapshot in write_stand_in_cache(args.hub_cache, args.seed, args.overwrite).items():
        print(f"{model}: {snapshot}")
    print(f"stand-ins written; run the paper profile against them with HF_HUB_CACHE={args.hub_cache}")
    return 0
