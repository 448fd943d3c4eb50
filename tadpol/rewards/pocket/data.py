"""Frames with diverse behaviour, captioned from the simulator state, for training a pocket model.

A policy that only ever hops forward teaches nothing about "moving backward"; random actions
alone mostly fall. So episodes come from a mix of behaviour sources (`SOURCES`):

  random    uniform random actions (flailing, mostly falling)
  quiet     small noisy actions around zero (standing, slow collapse)
  guided    a PD controller holds a random joint pose (plus action noise) while the root is driven
            kinematically: its forward velocity is set every step to a target drawn in
            [-2, 2.5] m/s (a quarter of the time in [-0.1, 0.1]) and its pitch is pulled towards a
            random lean in [-0.35, 0.35] rad,
            with a vertical hop every 20-40 steps half of the time. Speed and lean are drawn
            independently, so a caption about speed cannot be learnt from lean alone. (A
            horizontal force instead tips the body over about the foot; see the pocket notes.)
  kicked    a PD controller holds a random pose after a random forward/backward velocity kick

The dog has sources of its own (posed, walked, released, random, and the evaluation's rising probe:
tadpol/rewards/pocket/dog.py).

Episodes run 40-160 steps with the task's unhealthy-termination off (so fallen frames exist), one
env per process, reused across episodes (a second EGL env made after the first is closed renders
black frames: see `check_not_blank`). Each frame keeps its episode and step, so two-frame
examples (frame t - gap beside frame t) can be cut from the same arrays.
"""

from __future__ import annotations

import multiprocessing as mp
from dataclasses import dataclass

import numpy as np

from tadpol.errors import TadpolError
from tadpol.rewards.pocket.captions import root_state, rules_for

SOURCES = ("random", "quiet", "guided", "kicked")
SOURCE_WEIGHTS = (0.15, 0.15, 0.55, 0.15)


@dataclass
class FrameSet:
    """Frames uint8 [N, H, W, 3] with, per frame, its episode, step, root state (captions.RootState's
    fields) and caption label (index into `captions`, or -1 for no caption); `source` indexes the
    env's behaviour sources (`sources_for`)."""

    frames: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    height: np.ndarray
    angle: np.ndarray
    vx: np.ndarray
    label: np.ndarray
    source: np.ndarray
    captions: tuple[str, ...]
    roll: np.ndarray | None = None  # None: zeros (the planar Gym bodies)

    def __post_init__(self):
        if self.roll is None:
            self.roll = np.zeros(len(self.frames), np.float32)

    def __getitem__(self, quantity: str) -> np.ndarray:
        """A root-state column by name (what captions.Measure reads)."""
        return getattr(self, quantity)

    def __len__(self) -> int:
        return len(self.frames)

    def counts(self) -> dict[str, int]:
        out = {c: int((self.label == i).sum()) for i, c in enumerate(self.captions)}
        out["(no caption)"] = int((self.label < 0).sum())
        return out

    def previous_index(self, gap: int) -> np.ndarray:
        """For each frame, the index of the frame `gap` steps earlier in its episode (clamped to
        the episode's first frame): the left half of a two-frame example."""
        idx = np.arange(len(self))
        prev = idx - gap
        start = idx - self.step  # frames of an episode are stored consecutively from step 0
        return np.maximum(prev, start)

    @staticmethod
    def concat(parts: list[FrameSet]) -> FrameSet:
        offset, episodes = 0, []
        for p in parts:
            episodes.append(p.episode + offset)
            offset += int(p.episode.max()) + 1 if len(p) else 0

        def cat(name: str) -> np.ndarray:
            return np.concatenate([getattr(p, name) for p in parts])

        return FrameSet(cat("frames"), np.concatenate(episodes), cat("step"), cat("height"), cat("angle"),
                        cat("vx"), cat("label"), cat("source"), parts[0].captions, cat("roll"))


def check_not_blank(frames: np.ndarray) -> None:
    """Refuse all-black (or constant) renders: the symptom of a dead GL context."""
    if frames.size and int(frames.max()) - int(frames.min()) < 8:
        raise TadpolError("the renderer returned blank frames (a dead GL context?); collect in a fresh process")


def _pd_action(env, target: np.ndarray, kp: float, kd: float) -> np.ndarray:
    data = env.unwrapped.data
    q, qd = data.qpos[3:], data.qvel[3:]
    return np.clip(kp * (target - q) - kd * qd, -1.0, 1.0)


def sources_for(env_name: str) -> tuple[str, ...]:
    if env_name.startswith("dog-"):
        from tadpol.rewards.pocket.dog import DOG_SOURCES
        return DOG_SOURCES
    return SOURCES


def training_sources(env_name: str) -> tuple[str, ...]:
    """The behaviour sources the training mix draws from: the env's sources without the dog's
    evaluation probe (its weight is 0)."""
    if env_name.startswith("dog-"):
        from tadpol.rewards.pocket.dog import DOG_SOURCE_WEIGHTS, DOG_SOURCES
        return tuple(s for s, w in zip(DOG_SOURCES, DOG_SOURCE_WEIGHTS) if w > 0)
    return SOURCES


def _add_episode(cols: dict, frames: list, states: list, rules, episode: int, source: int) -> int:
    """One episode's frames (checked not blank) and per-frame columns appended to `cols` (the keys
    it was made with: the root-state columns among them are read from `states` by name), each
    frame labelled by `rules`' caption of its state (-1: none). Returns the number of frames."""
    frames = np.stack(frames)
    check_not_blank(frames)
    label_of = {c: i for i, c in enumerate(rules.captions)}
    cols["frames"].append(frames)
    cols["episode"].append(np.full(len(frames), episode))
    cols["step"].append(np.arange(len(frames)))
    for name in ("height", "angle", "vx", "roll"):
        if name in cols:
            cols[name].append(np.array([getattr(s, name) for s in states]))
    cols["label"].append(np.array([label_of.get(rules.caption(s), -1) for s in states]))
    cols["source"].append(np.full(len(frames), source))
    return len(frames)


def _frame_set(cols: dict, captions: tuple[str, ...]) -> FrameSet:
    cat = {k: np.concatenate(v) for k, v in cols.items()}
    return FrameSet(cat["frames"].astype(np.uint8), cat["episode"].astype(np.int64), cat["step"].astype(np.int64),
                    cat["height"].astype(np.float32), cat["angle"].astype(np.float32), cat["vx"].astype(np.float32),
                    cat["label"].astype(np.int64), cat["source"].astype(np.int64), captions,
                    cat["roll"].astype(np.float32) if "roll" in cat else None)


def collect_dog(env_name: str, n_frames: int, seed: int, size: int = 32, camera: str | None = None,
                only: str | None = None) -> FrameSet:
    """The dog's behaviour sources (tadpol/rewards/pocket/dog.py) until n_frames frames are collected:
    drawn with the training mix's weights, or every episode from source `only`."""
    from tadpol.envs import make
    from tadpol.rewards.pocket.captions import dog_state
    from tadpol.rewards.pocket.dog import ACTION_REPEAT, DOG_SOURCE_WEIGHTS, DOG_SOURCES, DogPoser, dog_episode

    weights = DOG_SOURCE_WEIGHTS if only is None else [float(s == only) for s in DOG_SOURCES]
    rules = rules_for(env_name)
    rng = np.random.default_rng(seed)
    env = make(env_name, size=size, render=True, camera=camera, action_repeat=ACTION_REPEAT, time_limit=100_000)
    poser = DogPoser(env)
    cols = {k: [] for k in ("frames", "episode", "step", "height", "angle", "vx", "roll", "label", "source")}
    total, episode = 0, 0
    try:
        while total < n_frames:
            source = int(rng.choice(len(DOG_SOURCES), p=weights))
            env.reset(seed=int(rng.integers(2**31)))
            frames, states = [], []
            for frame, vx in dog_episode(env, poser, DOG_SOURCES[source], int(rng.integers(40, 121)), rng):
                frames.append(frame)
                states.append(dog_state(env.unwrapped.physics, vx))
            total += _add_episode(cols, frames, states, rules, episode, source)
            episode += 1
    finally:
        env.close()
    return _frame_set(cols, rules.captions)


def collect(env_name: str, n_frames: int, seed: int, size: int = 32, camera: str | None = None) -> FrameSet:
    """Roll out the behaviour sources until n_frames frames are collected (one process), rendered
    from `camera` (None: the env's default view)."""
    from tadpol.envs import make

    if env_name.startswith("dog-"):
        return collect_dog(env_name, n_frames, seed, size, camera)
    rules = rules_for(env_name)
    rng = np.random.default_rng(seed)
    env = make(env_name, size=size, render=True, camera=camera,
               gym_kwargs={"terminate_when_unhealthy": False}, max_episode_steps=100_000)
    n_act = env.action_space.shape[0]
    cols = {k: [] for k in ("frames", "episode", "step", "height", "angle", "vx", "label", "source")}
    total, episode = 0, 0
    try:
        while total < n_frames:
            source = int(rng.choice(len(SOURCES), p=SOURCE_WEIGHTS))
            length = int(rng.integers(40, 161))
            _, info = env.reset(seed=int(rng.integers(2**31)))
            data = env.unwrapped.data
            target = rng.uniform(-0.6, 0.6, size=n_act)
            kp, kd = rng.uniform(1.0, 4.0), rng.uniform(0.05, 0.3)
            guided = SOURCES[source] == "guided"
            # A quarter of guided episodes stand (nearly) still: few other sources do.
            speed = rng.uniform(-0.1, 0.1) if rng.random() < 0.25 else rng.uniform(-2.0, 2.5)
            lean = rng.uniform(-0.35, 0.35)
            hop_every = int(rng.integers(20, 41)) if rng.random() < 0.5 else 0
            hop_speed = rng.uniform(0.8, 2.0)
            if SOURCES[source] == "kicked":
                data.qvel[0] = rng.uniform(0.6, 2.5) * (1.0 if rng.random() < 0.5 else -1.0)
            frames = [info["frame"]]
            states = [root_state(env, info)]
            for t in range(length - 1):
                if guided:
                    data.qvel[0] = speed
                    data.qvel[2] = -5.0 * (data.qpos[2] - lean)
                    if hop_every and t % hop_every == 0:
                        data.qvel[1] = hop_speed
                if SOURCES[source] == "random":
                    action = rng.uniform(-1, 1, size=n_act)
                elif SOURCES[source] == "quiet":
                    action = rng.normal(0, 0.1, size=n_act)
                else:
                    action = _pd_action(env, target, kp, kd) + rng.normal(0, 0.15, size=n_act)
                _, _, _, _, info = env.step(np.clip(action, -1, 1).astype(np.float32))
                frames.append(info["frame"])
                states.append(root_state(env, info))
            # The reset frame has no velocity of its own (x_velocity 0): give it the next step's.
            states[0] = type(states[0])(states[0].height, states[0].angle, states[1].vx)
            total += _add_episode(cols, frames, states, rules, episode, source)
            episode += 1
    finally:
        env.close()
    return _frame_set(cols, rules.captions)


def _collect_job(args):
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    return collect(*args)


def collect_parallel(env_name: str, n_frames: int, seed: int, size: int = 32, workers: int = 1,
                     camera: str | None = None) -> FrameSet:
    """`collect` split over worker processes (each its own env and GL context), seeds seed*1000+i."""
    if workers <= 1:
        return collect(env_name, n_frames, seed * 1000, size, camera)
    share = -(-n_frames // workers)
    jobs = [(env_name, share, seed * 1000 + i, size, camera) for i in range(workers)]
    with mp.get_context("spawn").Pool(workers) as pool:
        parts = pool.map(_collect_job, jobs)
    return FrameSet.concat(parts)
