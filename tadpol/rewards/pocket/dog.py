"""The dog's behaviour sources for pocket-model frames: posed, walked, released, random; rising.

Random actions make the dog fall over within a second and never stand on its hind legs, so most
frames are set kinematically: the root pose and joint angles are written into the simulator state
and only forward kinematics runs (no dynamics), then the body is lowered so that its lowest geom
touches the floor. Sources (`DOG_SOURCES`, drawn with `DOG_SOURCE_WEIGHTS`), one per episode:

  posed     one posture held for the episode with slowly drifting joints and heading: standing,
            on its hind legs, lying down, on its side, on its back; a third of the episodes
            that start on the side or back keep rolling about the torso's forward axis
  walked    a scripted trot: diagonal leg pairs swing in antiphase (amplitude and cadence grow with
            speed) while the root moves along its heading at a speed drawn in [0, 2.5] m/s (a
            quarter of the time standing still, legs quiet)
  released  a posture as in `posed`, then the physics runs from it under small random actions:
            the dog settles, slumps or topples as the simulator says
  random    uniform random actions from the task's own reset (mostly falling over)
  rising    kinematic: from standing up onto the hind legs, or down from them (half each), over a
            random part of the episode, the joints and pitch moving in proportion. Not in the
            training mix (weight 0): the evaluation's probe of the poses between "standing" and
            "on its hind legs", which no caption names (`RISE_PROBE`). Trained on as well (0.15
            of the episodes), it gave a model a little higher on the probe, no higher on the
            hind-legs measure and lower on standing's (results/README.md)

Every frame is one agent step of `action_repeat` control steps (TD-MPC's 2 for the dog: 0.03 s),
so a pair model's frame gap means the same time in collection and in an RL run. vx is the env's
own forward velocity: the difference of its odometer (`DogEnv.x_position`) over the frame,
advanced by the physics or, for kinematic frames, by `DogEnv.advance_odometer`.
"""

from __future__ import annotations

import numpy as np

DOG_SOURCES = ("posed", "walked", "released", "random", "rising")
DOG_SOURCE_WEIGHTS = (0.4, 0.3, 0.15, 0.15, 0.0)  # a zero weight draws as if the source were absent
RISE_PROBE = "rising"
POSTURES = ("standing", "hind legs", "lying", "side", "back")
POSTURE_WEIGHTS = (0.15, 0.3, 0.2, 0.15, 0.2)
ACTION_REPEAT = 2


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def root_quaternion(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Heading `yaw` about world z, then nose-up `pitch` (a rotation of -pitch about the body's y,
    which points to the dog's left), then `roll` about its own forward axis."""
    qz = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    qy = np.array([np.cos(-pitch / 2), 0.0, np.sin(-pitch / 2), 0.0])
    qx = np.array([np.cos(roll / 2), np.sin(roll / 2), 0.0, 0.0])
    return _quat_mul(_quat_mul(qz, qy), qx)


class DogPoser:
    """Writes poses into a dog env's simulator state (kinematic frames)."""

    def __init__(self, env):
        import mujoco

        self.env, self.core = env, env.unwrapped
        self.mujoco = mujoco
        self.m, self.d = self.core.mj_model, self.core.mj_data
        hinge = self.m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE
        self.hinges = np.flatnonzero(hinge)
        self.hinge_qpos = self.m.jnt_qposadr[self.hinges]
        self.low, self.high = self.m.jnt_range[self.hinges].T
        self.body_geoms = np.flatnonzero(self.m.geom_bodyid > 0)

    def hinge_index(self, name: str) -> int:
        """The index of hinge `name` among the hinges (the order `set` takes angles in)."""
        joint = self.mujoco.mj_name2id(self.m, self.mujoco.mjtObj.mjOBJ_JOINT, name)
        return int(np.flatnonzero(self.hinges == joint)[0])

    def set(self, joints: np.ndarray, yaw: float, pitch: float, roll: float, xy: np.ndarray) -> None:
        """Hinge angles (clipped to their ranges), root orientation and horizontal position; the
        body lowered (or raised) so that its lowest geom's bounding sphere just touches the floor."""
        d, m = self.d, self.m
        d.qpos[self.hinge_qpos] = np.clip(joints, self.low, self.high)
        d.qpos[3:7] = root_quaternion(yaw, pitch, roll)
        d.qpos[0:2] = xy
        d.qvel[:] = 0.0
        self.mujoco.mj_kinematics(m, d)
        lowest = float(np.min(d.geom_xpos[self.body_geoms, 2] - 0.5 * m.geom_rbound[self.body_geoms]))
        d.qpos[2] -= lowest
        self.mujoco.mj_forward(m, d)

    def posture(self, name: str, rng) -> tuple[np.ndarray, float, float]:
        """(hinge angles, pitch, roll) of a named posture with random variation."""
        joints = self.m.qpos0[self.hinge_qpos].copy()
        pitch, roll = rng.normal(0, 0.06), rng.normal(0, 0.05)
        noise = {"standing": 0.06, "hind legs": 0.15, "lying": 0.1, "side": 0.35, "back": 0.35}[name]
        joints += rng.normal(0, noise, size=joints.shape)

        def set_(pattern: str, value: float) -> None:  # both sides' joint ("X" -> L, R), each with its own noise
            for side in "LR":
                joints[self.hinge_index(pattern.replace("X", side))] = value + rng.normal(0, 0.1)

        if name == "hind legs":
            pitch = rng.uniform(0.9, 1.45)
            set_("hip_X_extend", rng.uniform(0.5, 1.05))
            set_("shoulder_X_extend", rng.uniform(-0.7, 0.4))
            set_("elbow_X", rng.uniform(-1.5, 0.0))
        elif name == "lying":
            fold = rng.uniform(0.7, 1.0)
            set_("hip_X_extend", 0.9 * fold)
            set_("knee_X", -1.9 * fold)
            set_("ankle_X", 1.0 * fold)
            set_("shoulder_X_extend", 0.9 * fold)
            set_("elbow_X", -1.7 * fold)
        elif name == "side":
            roll = rng.choice([-1.0, 1.0]) * rng.uniform(1.35, 1.8)
        elif name == "back":
            roll = rng.choice([-1.0, 1.0]) * rng.uniform(2.4, np.pi)
        return joints, pitch, roll

    def gait(self, base: np.ndarray, phase: float, amplitude: float) -> np.ndarray:
        """A trot's joint angles at `phase` (rad): left fore with right hind, right fore with left hind."""
        joints = base.copy()
        for side, offset in (("L", 0.0), ("R", np.pi)):
            fore, hind = phase + offset, phase + offset + np.pi
            for name, angle in ((f"shoulder_{side}_extend", amplitude * np.sin(fore)),
                                (f"elbow_{side}", -1.2 * amplitude * max(0.0, np.cos(fore))),
                                (f"hip_{side}_extend", amplitude * np.sin(hind)),
                                (f"knee_{side}", -1.2 * amplitude * max(0.0, np.cos(hind)))):
                joints[self.hinge_index(name)] += angle
        return joints


def dog_episode(env, poser: DogPoser, source: str, length: int, rng):
    """Yield (frame, vx) for one episode of `source` (the env already reset)."""
    episode = _DogEpisode(env, poser, rng)
    if source == "random":
        yield from episode.random(length)
    elif source == "walked":
        yield from episode.walked(length)
    elif source == RISE_PROBE:
        yield from episode.rising(length)
    else:
        yield from episode.posed(length, released=source == "released")


class _DogEpisode:
    """One episode's heading, ground position and odometer, and a method per behaviour source.
    Each draws from `rng` in a fixed order: the committed dog pocket model's frames depend on it."""

    def __init__(self, env, poser: DogPoser, rng):
        self.env, self.poser, self.rng = env, poser, rng
        self.core = env.unwrapped
        self.dt = self.core.dt
        self.x_prev = self.core.x_position()
        self.yaw = float(rng.uniform(0, 2 * np.pi))
        self.xy = poser.d.qpos[0:2].copy()

    def kinematic(self, joints, pitch, roll):
        """Set the pose (no physics); the frame and the odometer's speed since the last frame."""
        self.poser.set(joints, self.yaw, pitch, roll, self.xy)
        self.core.advance_odometer()
        x = self.core.x_position()
        vx, self.x_prev = (x - self.x_prev) / self.dt, x
        return self.env.render_frame(), vx

    def physical(self, action):
        """One env step under `action` (physics); its frame and x velocity."""
        _, _, _, _, info = self.env.step(np.clip(action, -1, 1).astype(np.float32))
        self.x_prev = self.core.x_position()
        return info["frame"], float(info["x_velocity"])

    def _start_at(self, joints, pitch, roll):
        self.poser.set(joints, self.yaw, pitch, roll, self.xy)
        self.core.start_odometer()
        self.x_prev = self.core.x_position()

    def random(self, length: int):
        for _ in range(length):
            yield self.physical(self.rng.uniform(-1, 1, size=self.env.action_space.shape[0]))

    def walked(self, length: int):
        """A scripted gait from the standing posture, a quarter of the episodes standing still."""
        rng = self.rng
        still = rng.random() < 0.25
        speed = 0.0 if still else rng.uniform(0.0, 2.5)
        amplitude = 0.0 if still else 0.15 + 0.3 * min(speed, 2.0) / 2.0 + rng.normal(0, 0.03)
        cadence = 2 * np.pi * (1.0 + 0.8 * speed) * rng.uniform(0.85, 1.15)  # rad/s of gait phase
        phase = rng.uniform(0, 2 * np.pi)
        base, _, _ = self.poser.posture("standing", rng)
        self._start_at(base, 0.0, 0.0)
        for _ in range(length):
            phase += cadence * self.dt
            self.yaw += rng.normal(0, 0.01)
            self.xy = self.xy + speed * self.dt * np.array([np.cos(self.yaw), np.sin(self.yaw)])
            yield self.kinematic(self.poser.gait(base, phase, amplitude), rng.normal(0, 0.03),
                                 rng.normal(0, 0.03))

    def rising(self, length: int):
        """Standing to hind legs (or back down) through the poses between, over part of the episode."""
        rng = self.rng
        low, _, _ = self.poser.posture("standing", rng)
        high, high_pitch, _ = self.poser.posture("hind legs", rng)
        span = rng.uniform(0.4, 0.9)  # the share of the episode the rise takes
        start = rng.uniform(0.0, 1.0 - span)
        lowering = rng.random() < 0.5
        self._start_at(high if lowering else low, high_pitch if lowering else 0.0, 0.0)
        for i in range(length):
            up = float(np.clip((i / max(length - 1, 1) - start) / span, 0.0, 1.0))
            up = 1.0 - up if lowering else up
            self.yaw += rng.normal(0, 0.01)
            yield self.kinematic((1.0 - up) * low + up * high, up * high_pitch + rng.normal(0, 0.02),
                                 rng.normal(0, 0.03))

    def posed(self, length: int, released: bool):
        """A posture drawn from POSTURES: released to physics under small actions, or held
        kinematically with drifting joints (and, on its side or back, sometimes rolling)."""
        rng = self.rng
        name = str(rng.choice(POSTURES, p=POSTURE_WEIGHTS))
        joints, pitch, roll = self.poser.posture(name, rng)
        self._start_at(joints, pitch, roll)
        if released:
            action_scale = rng.uniform(0.0, 0.3)
            for _ in range(length):
                yield self.physical(rng.normal(0, action_scale, size=self.env.action_space.shape[0]))
            return
        rolling = name in ("side", "back") and rng.random() < 0.35
        spin = rng.choice([-1.0, 1.0]) * rng.uniform(2.0, 6.0)  # rad/s about the forward axis
        drift = rng.normal(0, 0.01, size=joints.shape)
        for _ in range(length):
            joints = joints + drift + rng.normal(0, 0.005, size=joints.shape)
            self.yaw += rng.normal(0, 0.02)
            if rolling:
                roll = (roll + spin * self.dt + np.pi) % (2 * np.pi) - np.pi
            yield self.kinematic(joints, pitch, roll)
