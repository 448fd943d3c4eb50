"""The contract every tadpol environment keeps, whatever simulator suite it comes from.

A *core* env is a gymnasium env; beside it, a `Physics` view gives its MuJoCo state
(`mj_model`, `mj_data`), its control period `dt` (seconds per agent step, action repeat
included), `x_position()` (the agent's forward coordinate), and `cameras()` (camera name -> model
camera name or OrbitView; the first is the default). `TadpolEnv` wraps a core and adds,
identically for all of them:

- `info["frame"]`: the frame o_{t+1} rendered after the step (and o_0 at reset), when rendering is
  on: the pixels a text reward scores. The policy never sees it; it acts on the state observation.
- `info["gt_reward"]`, `info["x_position"]`, `info["x_velocity"]` every step, where x_velocity is
  (x_{t+1} - x_t) / dt, the same finite difference the Gym locomotion rewards use.
- `info["state"]`, when the `state` option is on: the simulator state as a dict of named
  quantities (tadpol.rewards.text2reward.read_state), what a state-based text reward
  (Text2Reward) scores instead of pixels.
- on the last step of an episode (terminated or truncated): `episode_return_gt`,
  `episode_length`, `episode_distance` = |x_T - x_0|, `episode_displacement` = x_T - x_0
  (signed: forward or back), `episode_total_velocity` = sum_t v_x (= displacement / dt exactly)
  and `episode_speed_sum` = sum_t |v_x|, the sum of speeds along x: the definition of the
  paper's Table 2 "total velocity" that fits its numbers (study/tables.py's table2 says why).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Protocol

import gymnasium as gym
import mujoco
import numpy as np

from tadpol.envs.floors import FLOORS, apply_floor
from tadpol.envs.render import QUALITIES, FrameRenderer, parse_size
from tadpol.errors import TadpolError, choices_error


@dataclass(frozen=True)
class EnvOptions:
    """Options every env accepts. `None` means the env's own default."""

    size: tuple[int, int] = (64, 64)
    camera: str | None = None
    floor: str | None = None
    render: bool = False
    state: bool = False
    quality: str = "fast"
    floor_seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "size", parse_size(self.size))
        if self.floor is not None and self.floor not in FLOORS:
            raise choices_error("floor", self.floor, FLOORS)
        if self.quality not in QUALITIES:
            raise choices_error("render quality", self.quality, QUALITIES)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


class Physics(Protocol):
    """What TadpolEnv needs to know of a core env's simulator."""

    mj_model: mujoco.MjModel
    mj_data: mujoco.MjData
    dt: float

    def x_position(self) -> float: ...

    def cameras(self) -> dict: ...


class TadpolEnv(gym.Wrapper):
    """Adds rendering for rewards and the tables' metrics to a core env (see module doc)."""

    def __init__(
        self, core: gym.Env, physics: Physics, options: EnvOptions, default_floor: str = "stock"
    ):
        super().__init__(core)
        self.options = options
        self._physics = physics
        self.floor = options.floor or default_floor
        apply_floor(physics.mj_model, self.floor, seed=options.floor_seed)
        views = physics.cameras()
        self.camera_names = tuple(views)
        self.camera = options.camera or next(iter(views))
        if self.camera not in views:
            raise choices_error("camera", self.camera, list(views))
        # The renderer is built even when per-step rendering is off, so `render_frame()` works
        # for videos; its GL context is only created on first use.
        self.renderer = FrameRenderer(
            physics.mj_model, options.size, self.camera, views, options.quality
        )
        self._x_prev = 0.0
        self._x_start = 0.0
        self._return_gt = 0.0
        self._total_velocity = 0.0
        self._speed_sum = 0.0
        self._length = 0

    @property
    def physics(self):
        """The core's Physics view (dt, x_position, the MuJoCo model and data)."""
        return self._physics

    def render_frame(self) -> np.ndarray:
        """The current state rendered as `uint8 [H, W, 3]`."""
        return self.renderer.render(self._physics.mj_data)

    @property
    def render_mode(self) -> str:
        return "rgb_array"

    def render(self) -> np.ndarray:
        """gymnasium's render(): the same frames (e.g. for RecordVideo)."""
        return self.render_frame()

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._x_start = self._x_prev = float(self._physics.x_position())
        self._return_gt = self._total_velocity = self._speed_sum = 0.0
        self._length = 0
        info = dict(info, x_position=self._x_prev, x_velocity=0.0)
        if self.options.render:
            info["frame"] = self.render_frame()
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        x = float(self._physics.x_position())
        velocity = (x - self._x_prev) / self._physics.dt
        self._x_prev = x
        self._return_gt += float(reward)
        self._total_velocity += velocity
        self._speed_sum += abs(velocity)
        self._length += 1
        info = dict(info, gt_reward=float(reward), x_position=x, x_velocity=velocity)
        if self.options.render:
            info["frame"] = self.render_frame()
        if self.options.state:
            from tadpol.rewards.text2reward.descriptions import read_state

            info["state"] = read_state(self, info, action)
        if terminated or truncated:
            info.update(
                episode_return_gt=self._return_gt,
                episode_length=self._length,
                episode_distance=abs(x - self._x_start),
                episode_displacement=x - self._x_start,
                episode_total_velocity=self._total_velocity,
                episode_speed_sum=self._speed_sum,
            )
        return obs, reward, terminated, truncated, info

    def close(self):
        self.renderer.close()
        super().close()


def split_options(name: str, options: dict, env_keys: tuple[str, ...]) -> tuple[EnvOptions, dict]:
    """Separate the common EnvOptions from an env family's own keyword arguments.

    Unknown keys are refused with the full list of what this env accepts.
    """
    common = {k: v for k, v in options.items() if k in EnvOptions.names()}
    own = {k: v for k, v in options.items() if k not in EnvOptions.names()}
    unknown = sorted(set(own) - set(env_keys))
    if unknown:
        valid = ", ".join(sorted(EnvOptions.names() + tuple(env_keys)))
        raise TadpolError(f"unknown option {unknown[0]!r} for env {name!r}; valid options: {valid}")
    return EnvOptions(**common), own
