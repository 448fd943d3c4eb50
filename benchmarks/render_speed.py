"""Frames per second for every env: stock Gymnasium / dm_control rendering against tadpol's.

Both are measured side by side in one run, on the same states, so only the ratio matters across
machines. Stock means the suite's own renderer as shipped (Gymnasium's `render_mode="rgb_array"`,
dm_control's `physics.render`), shadows, reflections and skybox included; ours is tadpol's
FrameRenderer at the default `fast` quality, and at `full` quality (the stock scene through our
renderer) as a check that the speed-up comes from the scene, not from the measurement.

    python benchmarks/render_speed.py [--sizes 64 256] [--frames 60] [--envs hopper dog-run]

Software EGL (Mesa llvmpipe) spreads a frame over worker threads unless LP_NUM_THREADS=0 (the
default here, as in tadpol's own processes: tadpol.envs.gl; --threads to change), which renders
in the calling thread: one core, the budget of one env runner.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--frames", type=int, default=60, help="frames timed per cell")
    parser.add_argument("--envs", nargs="+", default=None, help="default: every env")
    parser.add_argument("--threads", default="0", help="LP_NUM_THREADS for Mesa llvmpipe")
    parser.add_argument("--out", default=None, help="also write the table as markdown here")
    return parser.parse_args(argv)


def _states(env, n: int, seed: int = 0):
    """Walk a random-action rollout, yielding after each step (so both renderers see it)."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(n):
        action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
        yield


def _time(render, env, n):
    for _ in _states(env, 3):
        render()  # warm-up: context creation and texture upload are not per-frame costs
    total = 0.0
    for _ in _states(env, n, seed=1):
        start = time.perf_counter()
        frame = render()
        total += time.perf_counter() - start
    assert frame is not None and frame.std() > 1.0, "blank frame in the benchmark"
    return n / total


def stock_renderer(name: str, size: int):
    """The suite's own env and its own render call, as shipped."""
    import tadpol.envs as tenvs

    entry = tenvs.entry(name)
    if entry.suite == "gymnasium":
        import gymnasium as gym

        from tadpol.envs.gym_mujoco import GYM_TASKS

        env = gym.make(f"{GYM_TASKS[name].gym_name}-v5", render_mode="rgb_array",
                       width=size, height=size)
        return env, env.render
    # dm_control: our DogEnv holds the suite's physics; dm_control's physics.render is stock.
    # quality='full' leaves the model exactly as shipped ('fast' edits its lights/materials).
    env = tenvs.make(name, quality="full")
    physics = env.unwrapped.dm_env.physics
    return env, lambda: physics.render(height=size, width=size, camera_id=0)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    # Read when the GL backend is chosen, which importing tadpol.envs does: set it first.
    os.environ.setdefault("LP_NUM_THREADS", args.threads)
    import tadpol.envs as tenvs

    names = args.envs or list(tenvs.ENV_NAMES)
    rows = []
    print(f"GL backend: {tenvs.GL_BACKEND}, LP_NUM_THREADS={os.environ['LP_NUM_THREADS']}, "
          f"{args.frames} frames per cell", flush=True)
    for name in names:
        for size in args.sizes:
            cells = {}
            env, render = stock_renderer(name, size)
            cells["stock"] = _time(render, env, args.frames)
            env.close()
            for quality in ("full", "smooth", "fast"):
                env = tenvs.make(name, size=size, quality=quality)
                cells[quality] = _time(env.render_frame, env, args.frames)
                env.close()
            ratio = cells["fast"] / cells["stock"]
            rows.append((name, size, cells["stock"], cells["full"], cells["smooth"], cells["fast"],
                         ratio))
            print(f"{name:26s} {size:4d}^2  stock {cells['stock']:7.1f}  ours: full "
                  f"{cells['full']:7.1f}  smooth {cells['smooth']:7.1f}  fast {cells['fast']:7.1f}"
                  f" frames/s  fast/stock {ratio:5.1f}x", flush=True)
    lines = ["| env | size | stock frames/s | ours, full | ours, smooth | ours, fast (default) "
             "| fast / stock |", "|---|---|---|---|---|---|---|"]
    lines += [f"| {n} | {s}^2 | {a:.1f} | {b:.1f} | {m:.1f} | {c:.1f} | {r:.1f}x |"
              for n, s, a, b, m, c, r in rows]
    table = "\n".join(lines)
    print("\n" + table)
    hopper64 = [r for r in rows if r[0] == "hopper" and r[1] == 64]
    if hopper64:
        fast, ratio = hopper64[0][-2:]
        print(f"\ntargets, hopper 64^2: fast/stock {ratio:.1f}x (target >= 10x), "
              f"fast {fast:.0f} frames/s on LP_NUM_THREADS={os.environ['LP_NUM_THREADS']} "
              f"(target >= 100)")
    if args.out:
        from tadpol.io import write_text

        write_text(args.out, f"command: {' '.join(sys.argv)}\n\n{table}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
