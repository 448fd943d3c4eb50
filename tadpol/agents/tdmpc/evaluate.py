"""Deterministic evaluation of a TD-MPC module (planner mean action), dog returns, videos.

`rollout(module, env, ...)` plays episodes with the planner's mean action and its warm start
(exactly what the env runners do with explore=False). For the dog, `dog_task_returns` scores one
rollout with several dm_control dog tasks' ground-truth rewards at once: the tasks share the
physics, the initial-state distribution and the observation, and differ only in the reward
function of the state (stand: posture; walk / trot / run: posture x forward-speed term at 1 / 3
/ 9 m/s), so a policy trained on one task's env (or on a text reward) is scored with the others'
rewards on the very same trajectory. `RewardTap` computes those rewards after every control step
(inside the action repeat), as the other tasks' envs would have; a test checks that it equals the
env's own reward for the env's own task. The dog's posture over the same episodes is read by the
caption rules of its pocket model (tadpol.rewards.pocket.captions.posture_of): `eval/posture/...`
holds the mean torso height, pitch, |roll| and forward velocity, and the share of steps each
caption names.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

DOG_EVAL_TASKS = ("run", "walk", "stand")
"""dog-run is the paper's Table 3 metric; walk and stand beside it."""


def _task(name: str):
    from dm_control.suite import dog

    if name == "stand":
        return dog.Stand(random=0)
    speeds = {"walk": dog._WALK_SPEED, "trot": dog._TROT_SPEED, "run": dog._RUN_SPEED}
    return dog.Move(move_speed=speeds[name], random=0)


class RewardTap:
    """Wraps a DogEnv's dm_control Environment: after each control step, adds every listed
    task's reward for the new state to `totals` (the env's own reward is untouched)."""

    def __init__(self, dm_env, tasks: tuple[str, ...]):
        self._env = dm_env
        self.names = tuple(tasks)
        self.tasks = {name: _task(name) for name in self.names}
        self.totals = dict.fromkeys(self.names, 0.0)

    def __getattr__(self, name):
        return getattr(self._env, name)

    def _sync(self) -> None:
        # Stand's reward reads the stand heights and body weight measured at reset.
        own = self._env.task
        for task in self.tasks.values():
            task._stand_height = own._stand_height
            task._body_weight = own._body_weight

    def reset(self):
        step = self._env.reset()
        self._sync()
        self.totals = dict.fromkeys(self.names, 0.0)
        return step

    def step(self, action):
        step = self._env.step(action)
        physics = self._env.physics
        for name, task in self.tasks.items():
            self.totals[name] += float(task.get_reward(physics))
        return step


def tap_dog_rewards(env, tasks: tuple[str, ...] = DOG_EVAL_TASKS) -> RewardTap:
    """Install a RewardTap into a tadpol dog env (TadpolEnv around DogEnv)."""
    core = env.unwrapped
    if not hasattr(core, "dm_env"):
        raise ValueError("dog task rewards need a dog env")
    if isinstance(core.dm_env, RewardTap):
        return core.dm_env
    tap = RewardTap(core.dm_env, tasks)
    core.dm_env = tap
    return tap


def rollout(module, env, episodes: int, seed: int, explore: bool = False, tap=None,
            frames: list | None = None, max_frames: int | None = None) -> list[dict]:
    """Play `episodes` episodes (seeds seed, seed+1, ...) with the module's planner; one dict
    per episode: the env's episode_* metrics (or the summed reward), with the tapped tasks'
    returns as `return_<task>`. With `frames` a list, rendered frames are appended to it (up to
    `max_frames`)."""
    from tadpol.envs.dog import DogEnv
    from tadpol.rewards.pocket.captions import posture_of, root_state, rules_for

    # The dog's posture, read by the rules its pocket model was captioned with.
    core = env.unwrapped
    rules = rules_for(f"dog-{core.task_name}") if isinstance(core, DogEnv) else None
    results = []
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        state = None
        total, length, done = 0.0, 0, False
        states = []
        while not done:
            if frames is not None and (max_frames is None or len(frames) < max_frames):
                frames.append(env.render())
            action, state = module.act(np.asarray(obs, np.float32)[None], state, explore)
            obs, reward, terminated, truncated, info = env.step(_to_env(env, action[0]))
            total += float(reward)
            length += 1
            done = terminated or truncated
            if rules is not None:
                states.append(root_state(env, info))
        row = {k2: v for k2, v in info.items() if k2.startswith("episode_")}
        row.setdefault("episode_return_gt", total)
        row.setdefault("episode_length", length)
        if tap is not None:
            row.update({f"return_{name}": value for name, value in tap.totals.items()})
        if rules is not None:
            row.update({f"posture/{key}": value for key, value in posture_of(states, rules).items()})
        results.append(row)
    return results


def _to_env(env, action: np.ndarray) -> np.ndarray:
    """[-1, 1] -> the env's action box (what RLlib's normalize_actions does)."""
    space = env.action_space
    low, high = np.asarray(space.low, np.float32), np.asarray(space.high, np.float32)
    return (low + (np.clip(action, -1.0, 1.0) + 1.0) * 0.5 * (high - low)).astype(np.float32)


def summarize(rows: list[dict], prefix: str = "eval/") -> dict:
    """Metrics rows -> the PPO runs' eval columns, plus `eval/dog-<task>_return_mean`."""
    from tadpol.agents.metrics import episode_summary

    out = episode_summary(rows, prefix=prefix)
    tasks = sorted({k[len("return_"):] for r in rows for k in r if k.startswith("return_")})
    for task in tasks:
        values = [r[f"return_{task}"] for r in rows if f"return_{task}" in r]
        out[f"{prefix}dog-{task}_return_mean"] = float(np.mean(values))
        out[f"{prefix}dog-{task}_return_max"] = float(np.max(values))
    postures = sorted({k for r in rows for k in r if k.startswith("posture/")})
    for key in postures:
        out[f"{prefix}{key}_mean"] = float(np.mean([r[key] for r in rows if key in r]))
    return out


def evaluate(module, env_name: str, env_options: dict, episodes: int, seed: int,
             video: Path | None = None, video_frames: int = 500, fps: int = 30) -> dict:
    """Deterministic evaluation on a fresh env (no text reward: ground truth only); for a dog
    env also the dog-run / dog-walk / dog-stand returns of the same episodes. With `video`,
    the first `video_frames` frames are written there (mp4 or gif)."""
    from tadpol.envs import make

    options = dict(env_options)
    options["render"] = False
    env = make(env_name, **options)
    try:
        tap = tap_dog_rewards(env) if env_name.startswith("dog-") else None
        frames = [] if video is not None else None
        rows = rollout(module, env, episodes, seed, tap=tap, frames=frames, max_frames=video_frames)
        if video is not None and frames:
            write_video(Path(video), frames, fps)
    finally:
        env.close()
    return summarize(rows)


def write_video(path: Path, frames: list, fps: int = 30) -> None:
    import imageio.v2 as imageio

    from tadpol.io import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        imageio.mimwrite(tmp, frames, fps=fps,
                         **({"macro_block_size": 1} if tmp.suffix == ".mp4" else {}))
