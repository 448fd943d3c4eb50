"""What a Text2Reward function sees: a Pythonic description of each env's state, and the state itself.

Text2Reward prompts a language model with the instruction and a description of the environment's
state written as a Python class (attribute, type, comment); the model writes a dense reward
function over those attributes. Here the function is `compute_dense_reward(state) -> float`, and
`state` is a read-only object with exactly the attributes of the env's description (numpy arrays
and floats), read after the env step by `read_state(env, info, action)`.

Descriptions (the `ENV_KINDS`): hopper, walker2d, inverted-double-pendulum (Gymnasium MuJoCo) and
dog (DeepMind Control's dog: every dog-TASK env). Fields come from the simulator (MuJoCo qpos /
qvel, body positions, dm_control's dog sensors) plus TadpolEnv's per-step info (x_velocity, the
finite difference the Gym rewards use; the dog's odometer) and the action just applied.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from tadpol.errors import TadpolError, choices_error

ENV_KINDS = ("hopper", "walker2d", "inverted-double-pendulum", "dog")

HOPPER = '''class HopperState:
    """Gymnasium Hopper: a 2-D one-legged robot (torso, thigh, leg, foot) hopping along x on a flat floor.
    Read after each env step (one step = 0.008 s). The episode ends when the hopper is unhealthy:
    torso_height <= 0.7, |torso_angle| >= 0.2, or any other state value beyond +-100."""
    x_position: float               # torso x (m); forward is +x
    x_velocity: float               # forward speed (m/s) over the last step, (x_{t+1} - x_t) / dt
    torso_height: float             # torso z (m); ~1.25 standing upright
    torso_angle: float              # torso pitch (rad), 0 = upright
    z_velocity: float               # torso vertical speed (m/s)
    angular_velocity: float         # torso pitch rate (rad/s)
    joint_angles: np.ndarray        # shape (3,): thigh, leg, foot hinge angles (rad)
    joint_velocities: np.ndarray    # shape (3,): their angular velocities (rad/s)
    foot_height: float              # z of the foot body (m)
    action: np.ndarray              # shape (3,): torques applied at thigh, leg, foot, each in [-1, 1]
    dt: float                       # seconds per env step (0.008)
'''

WALKER2D = '''class Walker2dState:
    """Gymnasium Walker2d: a 2-D two-legged robot (torso; right and left thigh, leg, foot) moving along x.
    Read after each env step (one step = 0.008 s). The episode ends when it is unhealthy:
    torso_height outside (0.8, 2.0) or |torso_angle| >= 1."""
    x_position: float               # torso x (m); forward is +x
    x_velocity: float               # forward speed (m/s) over the last step
    torso_height: float             # torso z (m); ~1.25 standing upright
    torso_angle: float              # torso pitch (rad), 0 = upright
    z_velocity: float               # torso vertical speed (m/s)
    angular_velocity: float         # torso pitch rate (rad/s)
    joint_angles: np.ndarray        # shape (6,): right thigh, leg, foot, left thigh, leg, foot (rad)
    joint_velocities: np.ndarray    # shape (6,): their angular velocities (rad/s)
    foot_heights: np.ndarray        # shape (2,): z of the right and left foot bodies (m)
    action: np.ndarray              # shape (6,): torques at the six hinges, each in [-1, 1]
    dt: float                       # seconds per env step (0.008)
'''

INVERTED_DOUBLE_PENDULUM = '''class InvertedDoublePendulumState:
    """Gymnasium InvertedDoublePendulum: a cart sliding along x carrying two hinged poles, one on the other.
    Read after each env step (one step = 0.05 s). The episode ends when tip_height <= 1."""
    cart_position: float                 # cart x (m)
    cart_velocity: float                 # cart speed (m/s)
    pole_angles: np.ndarray              # shape (2,): lower pole angle from vertical, upper pole angle relative to the lower (rad)
    pole_angular_velocities: np.ndarray  # shape (2,): their angular velocities (rad/s)
    tip_x: float                         # x of the upper pole's tip (m)
    tip_height: float                    # z of the upper pole's tip (m); ~1.2 when both poles are vertical
    action: np.ndarray                   # shape (1,): force on the cart, in [-1, 1]
    dt: float                            # seconds per env step (0.05)
'''

# No task targets (target speeds, standing heights): those are terms of the env's own reward,
# which Text2Reward's template does not give the language model.
DOG = '''class DogState:
    """DeepMind Control's dog: a quadruped with 38 actuators on a flat floor. Read after each env step."""
    torso_height: float             # z of the torso (m)
    pelvis_height: float            # z of the pelvis (m)
    upright: np.ndarray             # shape (3,): world-z component of the skull, torso and pelvis z axes (1 = upright)
    forward_velocity: float         # centre-of-mass speed along the torso's forward axis (m/s)
    com_velocity: np.ndarray        # shape (3,): centre-of-mass velocity in the torso frame (forward, left, up) (m/s)
    distance: float                 # distance run forward since the episode began (m)
    joint_angles: np.ndarray        # shape (73,): all hinge joint angles (rad)
    joint_velocities: np.ndarray    # shape (73,): their velocities (rad/s)
    foot_forces: np.ndarray         # shape (12,): force sensors of the 4 feet/hands, 3 components each (N)
    touch_sensors: np.ndarray       # shape (4,): touch sensors of the palms and soles (N)
    action: np.ndarray              # shape (38,): actuator commands, each in [-1, 1]
    dt: float                       # seconds per env step (0.015 x action repeat)
'''

DESCRIPTIONS = {"hopper": HOPPER, "walker2d": WALKER2D, "inverted-double-pendulum": INVERTED_DOUBLE_PENDULUM,
                "dog": DOG}


def _fields(description: str) -> tuple[str, ...]:
    names = []
    for line in description.splitlines():
        head = line.split("#")[0].strip()
        if ":" in head and not head.startswith(("class", '"')) and head.split(":")[0].isidentifier():
            names.append(head.split(":")[0])
    return tuple(names)


# Attribute names of each kind's state, in description order (the sandbox allows exactly these).
STATE_FIELDS = {kind: _fields(text) for kind, text in DESCRIPTIONS.items()}


def env_kind(name: str) -> str:
    """The description an env name uses: 'dog-walk' -> 'dog'; the Gym names are their own."""
    if not isinstance(name, str):
        raise TadpolError(f"text2reward env must be a name, got {name!r}")
    if name in ENV_KINDS:
        return name
    if name.startswith("dog-"):
        return "dog"
    raise choices_error("text2reward env", name, (*ENV_KINDS, "dog-TASK"))


def read_state(env, info: Mapping | None = None, action=None) -> dict:
    """The state dict a Text2Reward function scores, read from a tadpol env after `env.step(action)`.

    `info` is that step's info (for x_velocity / the dog's odometer; without it they are taken
    from the simulator's instantaneous velocity). Values are numpy float64 arrays and floats.
    """
    core = env.unwrapped
    info = dict(info or {})
    name = type(core).__name__
    act = None if action is None else np.asarray(action, dtype=np.float64).ravel().copy()
    if name == "DogEnv":
        ph = core.physics
        height = np.asarray(ph.torso_pelvis_height(), np.float64)
        com = np.asarray(ph.torso_com_velocity(), np.float64)
        state = {
            "torso_height": float(height[0]), "pelvis_height": float(height[1]),
            "upright": np.asarray(ph.upright(), np.float64).copy(),
            "forward_velocity": float(info.get("com_forward_velocity", com[0])),
            "com_velocity": com.copy(), "distance": float(info.get("x_position", core.x_position())),
            "joint_angles": np.asarray(ph.joint_angles(), np.float64),
            "joint_velocities": np.asarray(ph.joint_velocities(), np.float64),
            "foot_forces": np.asarray(ph.foot_forces(), np.float64).ravel().copy(),
            "touch_sensors": np.asarray(ph.touch_sensors(), np.float64).ravel().copy(),
            "action": act if act is not None else np.zeros(core.action_space.shape[0]),
            "dt": float(core.dt),
        }
        return state
    data, model = core.data, core.model
    qpos, qvel = np.asarray(data.qpos, np.float64), np.asarray(data.qvel, np.float64)
    zeros = np.zeros(int(np.prod(core.action_space.shape)))
    body_z = lambda body: float(data.xpos[model.body(body).id][2])  # noqa: E731
    if name in ("HopperEnv", "Walker2dEnv"):
        state = {
            "x_position": float(qpos[0]), "x_velocity": float(info.get("x_velocity", qvel[0])),
            "torso_height": float(qpos[1]), "torso_angle": float(qpos[2]),
            "z_velocity": float(qvel[1]), "angular_velocity": float(qvel[2]),
            "joint_angles": qpos[3:].copy(), "joint_velocities": qvel[3:].copy(),
            "action": act if act is not None else zeros, "dt": float(core.dt),
        }
        if name == "HopperEnv":
            state["foot_height"] = body_z("foot")
        else:
            state["foot_heights"] = np.array([body_z("foot"), body_z("foot_left")])
        return state
    if name == "InvertedDoublePendulumEnv":
        tip = np.asarray(data.site_xpos[0], np.float64)
        return {
            "cart_position": float(qpos[0]), "cart_velocity": float(qvel[0]),
            "pole_angles": qpos[1:3].copy(), "pole_angular_velocities": qvel[1:3].copy(),
            "tip_x": float(tip[0]), "tip_height": float(tip[2]),
            "action": act if act is not None else zeros, "dt": float(core.dt),
        }
    raise TadpolError(f"text2reward has no state description for {name}; known: {', '.join(ENV_KINDS)}")


def check_state(state, kind: str, row: int = 0) -> dict:
    """A state mapping with every field of `kind` (extra keys are ignored), as plain numbers/arrays."""
    if not isinstance(state, Mapping):
        raise TadpolError(f"text2reward state {row} must be a mapping of field -> value, got {type(state).__name__}")
    missing = [f for f in STATE_FIELDS[kind] if f not in state]
    if missing:
        raise TadpolError(f"text2reward state {row} lacks {', '.join(missing[:4])} for the {kind} description "
                          "(read states with tadpol.rewards.text2reward.read_state(env, info, action))")
    out = {}
    for f in STATE_FIELDS[kind]:
        v = state[f]
        if isinstance(v, (list, tuple, np.ndarray)):
            arr = np.array(v, dtype=np.float64)  # a copy the function cannot change
            arr.setflags(write=False)
            out[f] = arr
        else:
            try:
                out[f] = float(v)
            except (TypeError, ValueError):
                raise TadpolError(f"text2reward state {row} field {f} is not a number or array: {v!r}") from None
    return out
