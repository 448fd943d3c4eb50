"""Gymnasium's MuJoCo tasks (Hopper, Walker2d, InvertedDoublePendulum) under the tadpol contract.

The tasks are built with `gymnasium.make` exactly as shipped (time limit, reward, termination);
only their rendering goes through tadpol's FrameRenderer. v5 is the default; v4 is selectable
(the paper used Hopper-v3, Walker2d-v4 and InvertedDoublePendulum-v4; v3 needs mujoco-py, which
no longer installs, and v4 has the same dynamics and reward as v3 for these tasks).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from tadpol.envs.base import EnvOptions, TadpolEnv
from tadpol.envs.render import OrbitView
from tadpol.errors import choices_error

GYM_VERSIONS = ("v5", "v4")
# Keyword arguments passed through to gymnasium.make (e.g. terminate_when_unhealthy=False to
# keep fallen frames, reset_noise_scale, ...); `version` is ours.
GYM_OPTION_KEYS = ("version", "max_episode_steps", "gym_kwargs")


@dataclass(frozen=True)
class GymTask:
    gym_name: str  # without version suffix
    # Gymnasium's own default view for the task: the model camera 'track' where the XML has it,
    # otherwise the orbit view of its DEFAULT_CAMERA_CONFIG.
    stock_view: str | OrbitView
    # The extra view that keeps the whole agent and a stretch of floor in frame.
    side_distance: float
    # The `near` view's distance: the agent fills most of the frame's height.
    near_distance: float


GYM_TASKS = {
    "hopper": GymTask("Hopper", "track", 3.0, 2.2),
    "walker2d": GymTask("Walker2d", "track", 4.0, 2.5),
    "inverted-double-pendulum": GymTask(
        "InvertedDoublePendulum",
        OrbitView(distance=4.1225, lookat=(0.0, 0.0, 0.1225), elevation=-20.0),
        4.1225,
        4.1225,
    ),
}


class GymPhysics:
    """The Physics view (see tadpol.envs.base) of a Gymnasium MujocoEnv."""

    def __init__(self, env: gym.Env, task: GymTask):
        self._mujoco_env = env.unwrapped
        self._task = task

    @property
    def mj_model(self):
        return self._mujoco_env.model

    @property
    def mj_data(self):
        return self._mujoco_env.data

    @property
    def dt(self) -> float:
        return float(self._mujoco_env.dt)

    def x_position(self) -> float:
        # qpos[0] is the root's slide along x for Hopper/Walker2d (rootx) and the cart's slide
        # for the pendulum: the coordinate the Gym rewards differentiate.
        return float(self._mujoco_env.data.qpos[0])

    def cameras(self) -> dict:
        views = {"track": self._task.stock_view}
        # `side`: an orbit view following the agent's root body from the side, a little higher.
        views["side"] = OrbitView(
            distance=self._task.side_distance, elevation=-10.0, azimuth=90.0, track_body=1
        )
        # `raised`: the same, looking down at 25 degrees, so the floor's grid fills the lower part
        # of the frame and its shift between two frames shows the speed (in the stock view the floor
        # is a few rows at a small frame size; see tadpol/rewards/pocket).
        views["raised"] = OrbitView(
            distance=self._task.side_distance, elevation=-25.0, azimuth=90.0, track_body=1
        )
        # `near`: closer and a little lower than `raised`, so a thin body (Walker2d's legs overlap
        # in a side view) is more than a pixel wide at a small frame size while the floor still
        # fills the lower half.
        views["near"] = OrbitView(
            distance=self._task.near_distance, elevation=-20.0, azimuth=90.0, track_body=1
        )
        model_cams = [self.mj_model.camera(i).name for i in range(self.mj_model.ncam)]
        views.update({name: name for name in model_cams if name and name not in views})
        return views


def make_gym(name: str, options: EnvOptions, version: str = "v5", max_episode_steps=None,
             gym_kwargs: dict | None = None) -> TadpolEnv:
    task = GYM_TASKS[name]
    if version not in GYM_VERSIONS:
        raise choices_error("gymnasium version", version, GYM_VERSIONS)
    kwargs = dict(gym_kwargs or {})
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = int(max_episode_steps)
    with warnings.catch_warnings():
        # v4 is chosen on purpose (the paper's versions): Gymnasium's "out of date, upgrade to v5"
        # warning would only clutter every command's output, one-line errors included.
        warnings.filterwarnings("ignore", message=".*is out of date.*")
        env = gym.make(f"{task.gym_name}-{version}", **kwargs)
    physics = GymPhysics(env, task)
    return TadpolEnv(env, physics, options, default_floor="stock")


def observation_size(env: gym.Env) -> int:
    return int(np.prod(env.observation_space.shape))
