"""An RPO/PPO run's trained policy as a video: the paper's text-to-video view of a run."""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from tadpol.errors import TadpolError


def render_policy_video(run_dir: Path, out: Path, steps: int = 1000, seed: int = 0, fps: int = 30,
                        size=None, with_reward: bool = False) -> dict:
    """Roll out RUN_DIR's newest checkpoint deterministically for `steps` frames (episodes
    restart when they end) and write them to `out`; with `with_reward` each frame carries the
    run's reward for it (text reward scored in-process, or the env's reward for gt runs)."""
    import imageio.v2 as imageio

    from tadpol.agents.rpo.policy import trained_policy
    from tadpol.agents.train import latest_checkpoint, read_settings
    from tadpol.envs import make
    from tadpol.envs.sheet import caption
    from tadpol.io import atomic_path

    run_dir = Path(run_dir)
    settings = read_settings(run_dir)
    if latest_checkpoint(run_dir) is None:
        raise TadpolError(f"{run_dir} has no checkpoint to render")
    options = dict(settings.env_options, render=True, state=False)
    if size is not None:
        options["size"] = size
    env = make(settings.env, **options)  # built first: a bad --size fails before Ray starts
    with contextlib.closing(env), trained_policy(run_dir) as (_, act):
        client = None
        if with_reward and settings.spec is not None:
            from tadpol.service import RewardClient

            client = RewardClient(settings.spec, use_service=False)
        frames, rewards, gt_returns = [], [], []
        episode, t = 0, 0
        obs, info = env.reset(seed=seed)
        frames.append(info["frame"])
        rewards.append(None)
        ret = 0.0
        keys, step_ids = [], []
        while len(frames) < steps:
            obs, reward, terminated, truncated, info = env.step(act(obs))
            ret += float(reward)
            frames.append(info["frame"])
            rewards.append(float(reward))
            keys.append(episode)
            step_ids.append(t)
            t += 1
            if terminated or truncated:
                gt_returns.append(round(ret, 3))
                obs, info = env.reset(seed=seed + episode + 1)
                episode, t, ret = episode + 1, 0, 0.0
                frames.append(info["frame"])
                rewards.append(None)
        if t > 0:
            gt_returns.append(round(ret, 3))
        if with_reward:
            stepped = [i for i, r in enumerate(rewards) if r is not None]
            if client is not None:
                scores = client.score(np.stack([frames[i] for i in stepped]), np.asarray(keys),
                                      np.asarray(step_ids))
                label = "text reward"
            else:
                scores = [rewards[i] for i in stepped]
                label = "env reward"
            values = dict(zip(stepped, scores))
            frames = [caption(f, f"{label} {values[i]:.4f}" if i in values else "reset")
                      for i, f in enumerate(frames)]
    with atomic_path(out) as tmp:
        imageio.mimwrite(tmp, frames, fps=fps,
                         **({"macro_block_size": 1} if tmp.suffix == ".mp4" else {}))
    return {"frames": len(frames), "episodes": max(len(gt_returns), 1), "gt_returns": gt_returns,
            "note": settings.note}
