"""`tadpol envs` and `tadpol render`."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tadpol.errors import TadpolError

VIDEO_SUFFIXES = (".mp4", ".gif")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def register(subparsers) -> None:
    envs = subparsers.add_parser("envs", help="list the environments with their sizes")
    envs.set_defaults(run=run_envs)

    render = subparsers.add_parser(
        "render",
        help="render an env to a PNG, or a random-action rollout to an mp4",
        description="Render ENV's first frame to a PNG, or with --steps N a random-action "
        "rollout to an mp4. ENV 'all' renders every env into one labelled contact sheet.",
    )
    render.add_argument("env", metavar="ENV", help="env name (see `tadpol envs`), or 'all'")
    render.add_argument("--out", required=True, type=Path, help="output .png, or .mp4/.gif")
    add_render_flags(render)
    render.add_argument("--steps", type=int, default=0,
                        help="random-action rollout length for a video (0: one frame)")
    render.add_argument("--seed", type=int, default=0)
    render.add_argument("--fps", type=int, default=30)
    render.set_defaults(run=run_render)


def add_render_flags(parser: argparse.ArgumentParser) -> None:
    """The rendering flags every command that renders shares (same names, same meaning)."""
    parser.add_argument("--size", default="256", help="frame size, N or HxW (default 256)")
    parser.add_argument("--camera", default=None, help="camera name (default: the env's own)")
    parser.add_argument("--floor", default=None, help="stock or grass (default: the env's own)")
    parser.add_argument("--quality", default="fast",
                        help="fast (default: no shadows, reflections, anti-aliasing), "
                             "smooth (fast with anti-aliasing) or full (as shipped)")


def render_options(args) -> dict:
    options = {"size": args.size, "quality": args.quality}
    if args.camera is not None:
        options["camera"] = args.camera
    if args.floor is not None:
        options["floor"] = args.floor
    return options


def run_envs(args) -> int:
    from tadpol.envs import ENVS, make

    rows = []
    for name, entry in ENVS.items():
        env = make(name)
        try:
            obs_dim = int(np.prod(env.observation_space.shape))
            act_dim = int(np.prod(env.action_space.shape))
            cameras = ", ".join(env.camera_names)
        finally:
            env.close()
        rows.append((name, entry.suite, str(obs_dim), str(act_dim), env.floor, cameras))
    header = ("name", "suite", "obs", "act", "floor", "cameras (first is default)")
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(len(header))]
    for row in [header] + rows:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())
    return 0


def _check_out(out: Path, video: bool) -> None:
    suffixes = VIDEO_SUFFIXES if video else IMAGE_SUFFIXES
    if out.suffix.lower() not in suffixes:
        kind = "a video (--steps > 0)" if video else "an image (no --steps)"
        raise TadpolError(f"output {out} must end in {' or '.join(suffixes)} for {kind}")


def run_render(args) -> int:
    from tadpol.envs import ENV_NAMES, make
    from tadpol.envs.sheet import contact_sheet
    from tadpol.io import atomic_path

    if args.steps < 0:
        raise TadpolError(f"--steps must be 0 or more, got {args.steps}")
    video = args.steps > 0
    _check_out(args.out, video)
    names = ENV_NAMES if args.env == "all" else (args.env,)
    options = render_options(args)
    # Build every env first, so a bad option fails before any work or any file is written.
    envs = {name: make(name, **options, render=True) for name in names}
    try:
        clips = {name: [] for name in names}
        for name, env in envs.items():
            rng = np.random.default_rng(args.seed)
            env.action_space.seed(args.seed)
            _, info = env.reset(seed=args.seed)
            clips[name].append(info["frame"])
            for _ in range(args.steps):
                action = rng.uniform(env.action_space.low, env.action_space.high)
                _, _, terminated, truncated, info = env.step(action.astype(np.float32))
                clips[name].append(info["frame"])
                if terminated or truncated:
                    _, info = env.reset()
        if len(names) == 1:
            frames = clips[names[0]]
        else:
            length = max(len(c) for c in clips.values())
            frames = [contact_sheet({n: c[min(i, len(c) - 1)] for n, c in clips.items()})
                      for i in range(length)]
    finally:
        for env in envs.values():
            env.close()

    import imageio.v2 as imageio

    with atomic_path(args.out) as tmp:
        if video:
            imageio.mimwrite(tmp, frames, fps=args.fps, **({"macro_block_size": 1}
                             if tmp.suffix == ".mp4" else {}))
        else:
            imageio.imwrite(tmp, frames[0])
    print(f"wrote {args.out} ({len(frames)} frame{'s' if len(frames) > 1 else ''}, "
          f"{frames[0].shape[1]}x{frames[0].shape[0]})")
    return 0
