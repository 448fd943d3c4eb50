"""DeepMind Control's dog (`dm_control.suite.dog`) as a gymnasium env.

    env = make_dog("run", EnvOptions(size=64, render=True), action_repeat=2)
    obs, info = env.reset(seed=0)          # obs: float32 [223]
    obs, r, terminated, truncated, info = env.step(env.action_space.sample())   # action: [-1, 1]^38

What the core env (`DogEnv`) does, and what it chose:

- Observation: dm_control's observation dict flattened to one float32 vector in the fixed order
  `OBS_KEYS` (the order `dog.Stand.get_observation_components` builds it in), 223 numbers:
  joint_angles 73, joint_velocites 73 (dm_control's spelling), torso_pelvis_height 2,
  z_projection 9, torso_com_velocity 3, inertial_sensors 9, foot_forces 12, touch_sensors 4,
  actuator_state 38. `DogEnv.obs_slices` gives each key's slice.
- Action: a Box [-1, 1]^38, clipped and mapped affinely onto the action spec's bounds (which are
  [-1, 1] for the dog too, so the map is the identity today; it is kept so that it stays right).
- `action_repeat` k: each agent step applies the action for k control steps (k * 0.015 s) and
  returns the *sum* of the k rewards (TD-MPC's convention for dog: k = 2). `dt` = k * 0.015 s.
- `time_limit` in agent steps, default `1000 // action_repeat` (dm_control's 15 s episode); the
  episode is *truncated* there. dm_control's own time limit is switched off (infinite), so its
  `time_step.last()` only happens on a true terminal (discount 0: `terminated`; the dog tasks have
  none) and never behind our back. A diverging simulation (dm_control's `PhysicsError`) ends the
  episode as truncated, with `info["physics_error"]`, and returns the last valid observation.
- Seeding: dm_control tasks draw the initial state (random heading, root velocities, actuator
  activations) from the task's `numpy.random.RandomState`. `reset(seed=s)` re-seeds that
  RandomState in place with `s`, so the first observation equals that of
  `suite.load("dog", task, task_kwargs={"random": s}).reset()`; `reset()` without a seed
  continues the stream. The MuJoCo model is never rebuilt (renderer and repainted floor stay).
- Forward coordinate (`x_position`): dm_control rewards `com_forward_velocity`, the velocity of
  the torso subtree's centre of mass (sensor `torso_linvel`; the torso is the root body, so this
  is the whole dog's COM) projected on the torso's own x axis, whichever way the dog faces. Every
  episode starts with a random heading and a random yaw rate (the dog spins at first), so neither
  world x nor the heading at reset is "forward". `x_position()` is therefore an *odometer*: the
  COM displacement along the dog's own forward axis, summed over control steps since reset
  (0 at reset). Each 0.015 s control step adds `(c1 - c0) . (a0 + a1) / 2`, with `c` the torso
  subtree COM (`data.subtree_com`) and `a` the torso's x axis (first column of `data.xmat`)
  before and after the step. TadpolEnv's `x_velocity` (its finite difference over `dt`) is then
  the mean of dm_control's forward velocity over the agent step (measured: 0.04 m/s rms apart
  from the trapezoid mean of the sensor, under random actions), and `episode_distance` is the
  net distance run forward. dm_control's instantaneous value is in
  `info["com_forward_velocity"]` and the COM's world position in `info["com_position"]`; with
  `reward_factors=True`, dm_control's reward factors (stand: torso height, pelvis height, upright,
  feet touch; move tasks add the forward term) after the step's last control step are in
  `info["reward_factors"]` (their product is that control step's reward).
- Cameras: `y-axis` (camera 0, dm_control's default: tracks the COM from the side), `x-axis`
  (tracks the COM from the +x side), `side` (an orbit view tracking the torso, a little farther
  out, like the Gym envs' `side`), `profile` (an orbit view 2 m from the torso that turns with
  the dog's heading, so its side is always in view: the pocket model's view).

`make_dog` wraps it in `TadpolEnv` with the grass floor by default (the paper repainted the dog's
terrain green); the dog's floor is the plane geom `floor` with dm_control's `grid` checker
material, which `apply_floor` repaints in place.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from tadpol.envs.base import EnvOptions, TadpolEnv
from tadpol.envs.render import OrbitView
from tadpol.errors import TadpolError, choices_error

DOG_TASKS = ("stand", "walk", "trot", "run")
DOG_OPTION_KEYS = ("action_repeat", "time_limit", "seed", "reward_factors")

# The camera names this env offers (the first is the default) and what they map to.
DOG_CAMERAS = ("y-axis", "x-axis", "side", "profile")

# dm_control's dog observation keys, in the order they are concatenated (dm_control's own order).
OBS_KEYS = (
    "joint_angles",
    "joint_velocites",
    "torso_pelvis_height",
    "z_projection",
    "torso_com_velocity",
    "inertial_sensors",
    "foot_forces",
    "touch_sensors",
    "actuator_state",
)
OBS_SIZE = 223
ACTION_SIZE = 38

# dm_control's dog episode: 15 s of 0.015 s control steps.
CONTROL_STEPS_PER_EPISODE = 1000


def _positive_int(name: str, value, allow_none: bool = False):
    if value is None and allow_none:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise TadpolError(f"{name} must be an integer >= 1, got {value!r}")
    if value < 1:
        raise TadpolError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def _check_task(task: str) -> str:
    if task not in DOG_TASKS:
        raise choices_error("dog task", task, DOG_TASKS)
    return task


def _seed_words(seed) -> np.ndarray | int:
    """A RandomState seed from a gymnasium seed (any non-negative int).

    Seeds below 2**32 are used as they are, so `seed=s` matches dm_control's `random=s`.
    """
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise TadpolError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    if seed < 2**32:
        return seed
    return np.random.SeedSequence(seed).generate_state(8)


class DogEnv(gym.Env):
    """dm_control dog task as a gymnasium env, and the `Physics` view `TadpolEnv` needs.

    See the module doc for the observation order, action mapping, action repeat, time limit,
    seeding and the forward coordinate.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1.0 / 0.015}  # per agent step

    def __init__(
        self,
        task: str = "run",
        action_repeat: int = 1,
        time_limit: int | None = None,
        seed: int | None = None,
        reward_factors: bool = False,
    ):
        super().__init__()
        self.task_name = _check_task(task)
        self.action_repeat = _positive_int("action_repeat", action_repeat)
        default_limit = max(1, CONTROL_STEPS_PER_EPISODE // self.action_repeat)
        self.time_limit = _positive_int("time_limit", time_limit, allow_none=True) or default_limit
        if seed is not None:
            seed = _seed_words(seed)
        # Recomputing the factors costs ~0.2 ms a control step (a third of the physics): opt-in.
        self.reward_factors = bool(reward_factors)

        # dm_control is slow to import; only dog envs pay for it.
        from dm_control import suite
        from dm_control.rl.control import PhysicsError

        self._physics_error = PhysicsError
        # Our own time limit (in agent steps) replaces dm_control's: its limit is infinite.
        self.dm_env = suite.load(
            "dog", task, task_kwargs={"random": seed, "time_limit": float("inf")}
        )
        self.physics = self.dm_env.physics
        self._control_timestep = float(self.dm_env.control_timestep())
        self.metadata = dict(self.metadata, render_fps=1.0 / self.dt)

        spec = self.dm_env.action_spec()
        self._act_low = np.asarray(spec.minimum, dtype=np.float64)
        self._act_high = np.asarray(spec.maximum, dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=spec.shape, dtype=np.float32)

        obs_spec = self.dm_env.observation_spec()
        if tuple(obs_spec) != OBS_KEYS:
            raise RuntimeError(
                f"dm_control's dog observation keys changed: {tuple(obs_spec)} != {OBS_KEYS}"
            )
        self.obs_slices: dict[str, slice] = {}
        start = 0
        for key in OBS_KEYS:
            n = int(np.prod(obs_spec[key].shape))
            self.obs_slices[key] = slice(start, start + n)
            start += n
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, shape=(start,), dtype=np.float32
        )

        import mujoco

        self._torso = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, "torso")
        self.start_odometer()
        self._steps = 0
        self._needs_reset = True
        self._last_obs: np.ndarray | None = None
        self.render_mode = None  # frames come from TadpolEnv.render()

    # -- the Physics protocol -------------------------------------------------------------

    @property
    def mj_model(self):
        return self.physics.model.ptr

    @property
    def mj_data(self):
        return self.physics.data.ptr

    @property
    def dt(self) -> float:
        """Seconds per agent step: dm_control's control timestep (0.015 s) x action_repeat."""
        return self._control_timestep * self.action_repeat

    def x_position(self) -> float:
        """Distance the dog's COM moved along its own forward axis since reset (module doc)."""
        return self._forward

    def forward_axis(self) -> np.ndarray:
        """The torso's x axis in world coordinates: the direction dm_control calls forward."""
        return self.mj_data.xmat[self._torso].reshape(3, 3)[:, 0].copy()

    def com_position(self) -> np.ndarray:
        """World position of the torso subtree's (the whole dog's) centre of mass."""
        return self.mj_data.subtree_com[self._torso].copy()

    def start_odometer(self) -> None:
        """Zero the odometer at the current pose (reset, or a pose written into the state)."""
        self._forward = 0.0
        self._com_prev = self.com_position()
        self._axis_prev = self.forward_axis()

    def advance_odometer(self) -> None:
        """Add the COM displacement along the forward axis since the last call (after every control
        step, or after a pose is written into the state)."""
        com, axis = self.com_position(), self.forward_axis()
        self._forward += float((com - self._com_prev) @ (0.5 * (self._axis_prev + axis)))
        self._com_prev, self._axis_prev = com, axis

    def cameras(self) -> dict:
        return {
            "y-axis": "y-axis",
            "x-axis": "x-axis",
            "side": OrbitView(distance=3.0, elevation=-15.0, azimuth=90.0, track_body=self._torso),
            "profile": OrbitView(distance=2.0, elevation=-10.0, azimuth=90.0, track_body=self._torso,
                                 follow_heading=True),
        }

    # -- gymnasium ------------------------------------------------------------------------

    def _flat_obs(self, observation) -> np.ndarray:
        return np.concatenate(
            [np.asarray(observation[key], dtype=np.float32).ravel() for key in OBS_KEYS]
        )

    def _reward_info(self) -> dict:
        info = {
            "com_forward_velocity": float(self.physics.com_forward_velocity()),
            "com_position": self.com_position(),
        }
        if self.reward_factors:
            factors = self.dm_env.task.get_reward_factors(self.physics)
            info["reward_factors"] = np.asarray(factors, dtype=np.float64)
        return info

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.dm_env.task.random.seed(_seed_words(seed))
        time_step = self.dm_env.reset()
        self.start_odometer()
        self._steps = 0
        self._needs_reset = False
        self._last_obs = self._flat_obs(time_step.observation)
        return self._last_obs.copy(), self._reward_info()

    def step(self, action):
        if self._needs_reset:
            raise TadpolError("DogEnv.step() called before reset() or after the episode ended")
        action = np.asarray(action, dtype=np.float64).reshape(self.action_space.shape)
        action = np.clip(action, -1.0, 1.0)
        ctrl = self._act_low + (action + 1.0) * 0.5 * (self._act_high - self._act_low)
        reward = 0.0
        terminated = ended = False
        info: dict = {}
        obs = self._last_obs
        for _ in range(self.action_repeat):
            try:
                time_step = self.dm_env.step(ctrl)
            except self._physics_error as error:
                info["physics_error"] = str(error)
                break
            self.advance_odometer()
            reward += float(time_step.reward or 0.0)
            obs = self._flat_obs(time_step.observation)
            if time_step.last():
                # dm_control's time limit is off, so this is a true terminal (discount 0).
                terminated = not time_step.discount
                ended = True
                break
        self._steps += 1
        truncated = not terminated and (
            ended or self._steps >= self.time_limit or "physics_error" in info
        )
        self._last_obs = obs
        if terminated or truncated:
            self._needs_reset = True
        if "physics_error" not in info:
            info.update(self._reward_info())
        return obs.copy(), reward, terminated, truncated, info

    def render(self):
        raise TadpolError(
            "DogEnv renders through TadpolEnv: build it with make_dog(...) and use "
            "env.render(), env.render_frame() or info['frame'] (options render=True)"
        )


def make_dog(task: str, options: EnvOptions | None = None, **own) -> TadpolEnv:
    """The dog task `task` (one of DOG_TASKS) with frames, metrics and the grass floor.

    `own` takes DOG_OPTION_KEYS: `action_repeat` (default 1), `time_limit` (agent steps, default
    1000 // action_repeat), `seed` (the task's initial RandomState; `reset(seed=)` overrides) and
    `reward_factors` (default False: put dm_control's reward factors in every step's info).
    """
    _check_task(task)
    unknown = sorted(set(own) - set(DOG_OPTION_KEYS))
    if unknown:
        valid = ", ".join(sorted(EnvOptions.names() + DOG_OPTION_KEYS))
        raise TadpolError(
            f"unknown option {unknown[0]!r} for env 'dog-{task}'; valid options: {valid}"
        )
    options = options if options is not None else EnvOptions()
    # Refuse a bad camera before paying for the model build.
    if options.camera is not None and options.camera not in DOG_CAMERAS:
        raise choices_error("camera", options.camera, DOG_CAMERAS)
    core = DogEnv(task, **own)
    return TadpolEnv(core, core, options, default_floor="grass")
