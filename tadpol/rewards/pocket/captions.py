"""Caption rules: the simulator state of one frame -> the caption a pocket model learns for it.

One rule set per env, and nothing else decides a caption: data collection labels frames with
`CaptionRules.caption`, the model card prints `CaptionRules.describe()`, the evaluation reads the
true caption through the same rules. A frame whose state falls between the thresholds gets no
caption (None): it is trained only as an unconditional example, so the captions stay crisp.

The state a rule reads is the root's (height z, pitch angle, forward velocity vx), which Hopper and
Walker2d both keep in qpos[1], qpos[2] and the finite difference of qpos[0]. Thresholds follow the
tasks' own health checks (Hopper: z > 0.7, |angle| < 0.2; Walker2d: 0.8 < z < 2, |angle| < 1),
loosened a little so that "falling down" means visibly fallen or tipping.

The dog (`DogCaptionRules`) reads its torso the way dm_control's dog task does: height is the
torso body's z (`torso_pelvis_height()[0]`), pitch and roll come from the torso's frame seen from
world z (`z_projection()`'s torso row), vx is the env's forward velocity (its odometer's finite
difference, `info['x_velocity']`). Its thresholds are fractions of the default pose's torso height
(0.415 m; dm_control's stand task rewards 0.9 of it).

Each rule set also names its measures: (name, caption, state quantity, sign), the rank correlations
of a caption's reward with the quantity it names that the evaluation reports and the training's
checkpoint selection reads.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tadpol.errors import TadpolError, choices_error
from tadpol.rewards.pocket.dog import RISE_PROBE

FALLING, FORWARD, STILL, BACKWARD = "falling down", "hopping forward", "standing still", "moving backward"
FORWARD_LABEL = 1  # CaptionRules.captions[1]: the env's own forward caption


@dataclass(frozen=True)
class RootState:
    """The quantities a caption rule reads (metres, radians, metres per second): torso height, torso
    pitch (`angle`; nose up positive), forward velocity, and torso roll about its own forward axis
    (0 upright, +-pi/2 on its side, +-pi on its back; the planar Gym bodies cannot roll: 0)."""

    height: float
    angle: float
    vx: float
    roll: float = 0.0


# The state quantities a measure can name: a FrameSet (or dict of arrays) -> one value per frame.
QUANTITIES = {
    "height": lambda s: np.asarray(s["height"]),
    "angle": lambda s: np.asarray(s["angle"]),
    "vx": lambda s: np.asarray(s["vx"]),
    "abs_roll": lambda s: np.abs(np.asarray(s["roll"])),
}


@dataclass(frozen=True)
class Measure:
    """A rank correlation the evaluation reports: caption's reward ~ sign * quantity."""

    name: str       # its column, e.g. "forward~vx"
    caption: str
    quantity: str   # a key of QUANTITIES
    sign: float = 1.0
    # Only frames whose |torso pitch| and |torso roll| are below this (rad); the others are NaN and
    # left out of the correlation. Torso height means "standing" only while the torso is level:
    # a dog on its hind legs holds its torso higher than a standing one.
    level_below: float | None = None
    # Read on every frame of this behaviour source, captioned or not, which the evaluation collects
    # as a probe of its own, instead of on the class-balanced captioned held-out frames: the poses
    # between two captions (a dog halfway up onto its hind legs has none) are where a reward that
    # an agent has to climb must still follow its quantity.
    source: str | None = None
    # Edges of the quantity's bins over which the evaluation reports where the caption's reward
    # ranks (its mean rank percentile among the measure's frames): the reward's profile along it.
    bins: tuple[float, ...] = ()

    def values(self, states) -> np.ndarray:
        values = self.sign * QUANTITIES[self.quantity](states)
        if self.level_below is None:
            return values
        level = (np.abs(np.asarray(states["angle"])) < self.level_below) & \
            (np.abs(np.asarray(states["roll"])) < self.level_below)
        return np.where(level, values, np.nan)


@dataclass(frozen=True)
class CaptionRules:
    env: str
    forward: str                  # the forward-motion caption ("hopping forward", "walking forward")
    min_height: float             # below: falling down
    max_abs_angle: float          # beyond: falling down
    moving_speed: float = 0.4     # |vx| above: moving forward / backward
    still_speed: float = 0.15     # |vx| below: standing still
    aliases: tuple[tuple[str, str], ...] = ()   # (alias prompt, caption)

    @property
    def captions(self) -> tuple[str, ...]:
        """The caption vocabulary, in label order (label i <-> captions[i]; the null label is len)."""
        return (FALLING, self.forward, STILL, BACKWARD)

    def caption(self, state: RootState) -> str | None:
        if state.height < self.min_height or abs(state.angle) > self.max_abs_angle:
            return FALLING
        if state.vx > self.moving_speed:
            return self.forward
        if state.vx < -self.moving_speed:
            return BACKWARD
        if abs(state.vx) < self.still_speed:
            return STILL
        return None  # between the thresholds: no caption, unconditional only

    @property
    def measures(self) -> tuple[Measure, ...]:
        """Reported by the evaluation; the first two (the speed ones) also select checkpoints."""
        return (Measure("forward~vx", self.forward, "vx"), Measure("backward~-vx", BACKWARD, "vx", -1.0),
                Measure("falling~-height", FALLING, "height", -1.0), Measure("forward~lean", self.forward, "angle"))

    @property
    def selection_measures(self) -> tuple[Measure, ...]:
        return self.measures[:2]

    def describe(self) -> list[str]:
        """The rules as lines for the model card and `tadpol models pocket` (first match wins)."""
        return [
            f"`{FALLING}`: torso height < {self.min_height} m or |torso angle| > {self.max_abs_angle} rad",
            f"`{self.forward}`: forward velocity > {self.moving_speed} m/s",
            f"`{BACKWARD}`: forward velocity < -{self.moving_speed} m/s",
            f"`{STILL}`: |forward velocity| < {self.still_speed} m/s",
            f"no caption (unconditional only): {self.still_speed} <= |forward velocity| <= {self.moving_speed} m/s",
        ]


DOG_STANDING, DOG_WALKING, DOG_LYING = "a dog standing", "a dog walking", "a dog lying down"
DOG_HIND_LEGS, DOG_ROLLING = "a dog standing on its hind legs", "a dog rolling on the ground"


@dataclass(frozen=True)
class DogCaptionRules:
    """The dog's postures from its torso (first match wins; see the module doc for the state)."""

    env: str
    stand_height: float = 0.415    # the default pose's torso height (m): the thresholds' unit
    hind_pitch: float = 0.8        # pitch above (rad, ~46 deg) and height above 1.1 x: on its hind legs
    hind_height: float = 1.1
    rolled: float = 1.2            # |roll| above (rad, ~69 deg) and height below 1.1 x: on its side or back
    upright: float = 0.5           # |pitch| and |roll| below: level on four legs (or lying level)
    lying_height: float = 0.7      # level and height below 0.7 x: lying down
    standing_height: float = 0.8   # level and height above 0.8 x: standing or walking
    walking_speed: float = 0.5     # vx above (m/s): walking (dm_control's walk task: 1 m/s)
    still_speed: float = 0.2       # |vx| below: standing
    aliases: tuple[tuple[str, str], ...] = (
        ("a dog standing on hind legs", DOG_HIND_LEGS), ("standing on its hind legs", DOG_HIND_LEGS),
        ("rolling on the ground", DOG_ROLLING), ("a dog lying on its back", DOG_ROLLING))

    @property
    def captions(self) -> tuple[str, ...]:
        return (DOG_STANDING, DOG_WALKING, DOG_LYING, DOG_HIND_LEGS, DOG_ROLLING)

    def caption(self, state: RootState) -> str | None:
        h = state.height / self.stand_height
        if state.angle > self.hind_pitch and h > self.hind_height:
            return DOG_HIND_LEGS
        if abs(state.roll) > self.rolled and h < self.hind_height:
            return DOG_ROLLING
        if abs(state.angle) < self.upright and abs(state.roll) < self.upright:
            if h < self.lying_height:
                return DOG_LYING
            if h > self.standing_height:
                if state.vx > self.walking_speed:
                    return DOG_WALKING
                if abs(state.vx) < self.still_speed:
                    return DOG_STANDING
        return None  # other (fallen askew, crouching, between speeds): unconditional only

    @property
    def measures(self) -> tuple[Measure, ...]:
        """The four that select checkpoints, then torso height among the level frames only (the
        frames where height tells standing from lying; on all frames the hind legs top it), then
        torso pitch on the rise from standing onto the hind legs (tadpol/rewards/pocket/dog.py's
        `rising` probe), whose middle no caption names and whose reward an agent has to climb."""
        return (*self.selection_measures,
                Measure("standing~level height", DOG_STANDING, "height", level_below=self.upright),
                Measure("hind legs~pitch, rising", DOG_HIND_LEGS, "angle", source=RISE_PROBE,
                        bins=(-np.inf, 0.25, 0.5, 0.65, self.hind_pitch, 1.0, np.inf)))

    @property
    def selection_measures(self) -> tuple[Measure, ...]:
        """Torso height for standing, pitch for the hind legs, |roll| for rolling, forward speed for
        walking: one measure per posture prompt."""
        return (Measure("standing~height", DOG_STANDING, "height"), Measure("hind legs~pitch", DOG_HIND_LEGS, "angle"),
                Measure("rolling~abs(roll)", DOG_ROLLING, "abs_roll"), Measure("walking~vx", DOG_WALKING, "vx"))

    def describe(self) -> list[str]:
        h = self.stand_height
        level = f"|pitch| < {self.upright} and |roll| < {self.upright} rad"
        return [
            f"`{DOG_HIND_LEGS}`: torso pitch > {self.hind_pitch} rad and torso height > {self.hind_height * h:.3f} m",
            f"`{DOG_ROLLING}`: |torso roll| > {self.rolled} rad (on its side or back) "
            f"and torso height < {self.hind_height * h:.3f} m",
            f"`{DOG_LYING}`: {level} and torso height < {self.lying_height * h:.3f} m",
            f"`{DOG_WALKING}`: {level}, torso height > {self.standing_height * h:.3f} m "
            f"and forward velocity > {self.walking_speed} m/s",
            f"`{DOG_STANDING}`: {level}, torso height > {self.standing_height * h:.3f} m "
            f"and |forward velocity| < {self.still_speed} m/s",
            "no caption (unconditional only): anything else (fallen askew, crouching, between the speeds)",
        ]


# Envs that share another's caption rules, and so its pocket model: the dog's tasks differ in their
# reward only (same body, grass floor and views), so one rule set and one model, filed under
# dog-stand, serve all of them.
SHARES_MODEL_OF = {"dog-walk": "dog-stand", "dog-trot": "dog-stand", "dog-run": "dog-stand"}

RULES = {
    "hopper": CaptionRules(
        "hopper", FORWARD, min_height=0.75, max_abs_angle=0.5,
        aliases=(("a one-legged stick figure jumping forward over a grid floor", FORWARD),
                 ("jumping forward", FORWARD), ("hopping backward", BACKWARD))),
    "walker2d": CaptionRules(
        "walker2d", "walking forward", min_height=0.8, max_abs_angle=1.0,
        aliases=(("a stick figure walking across a grid floor", "walking forward"),
                 ("walking backward", BACKWARD))),
    "dog-stand": DogCaptionRules("dog-stand"),
}


def rules_for(env: str) -> CaptionRules | DogCaptionRules:
    env = SHARES_MODEL_OF.get(env, env)
    if env not in RULES:
        raise choices_error("pocket-model env", env, list(RULES))
    return RULES[env]


def root_state(env, info: dict) -> RootState:
    """The RootState of a TadpolEnv after the step that returned `info` (vx: the env's own finite
    difference, info['x_velocity'])."""
    from tadpol.envs.dog import DogEnv

    core = env.unwrapped
    if isinstance(core, DogEnv):
        return dog_state(core.physics, float(info["x_velocity"]))
    qpos = core.data.qpos
    return RootState(height=float(qpos[1]), angle=float(qpos[2]), vx=float(info["x_velocity"]))


def dog_state(physics, vx: float) -> RootState:
    """The dog's torso as dm_control's dog task reads it: height `torso_pelvis_height()[0]`; world z
    in the torso's frame (`z_projection()[1]` = (zx, zy, zz)) gives pitch asin(zx) and roll
    atan2(zy, zz)."""
    zx, zy, zz = physics.z_projection()[1]
    return RootState(height=float(physics.torso_pelvis_height()[0]), angle=float(np.arcsin(np.clip(zx, -1, 1))),
                     vx=vx, roll=float(np.arctan2(zy, zz)))


# The posture a policy's evaluation reports: its name -> (the QUANTITIES key it is the mean of over
# the episodes' steps, what a table calls it). abs(roll): a dog on either side is rolled.
POSTURE = {"torso_height": ("height", "torso height (m)"),
           "torso_pitch": ("angle", "torso pitch (rad)"),
           "torso_abs_roll": ("abs_roll", "torso abs(roll) (rad)"),
           "forward_velocity": ("vx", "forward velocity (m/s)")}


def posture_of(states: list[RootState], rules: CaptionRules | DogCaptionRules) -> dict[str, float]:
    """What a run of states shows, by the same rules the pocket model was captioned with: the mean
    of each POSTURE quantity, and for every caption the share of the states it names
    (`share:<caption>`; the shares of no caption make up the rest)."""
    if not states:
        return {}
    columns = {name: [getattr(s, name) for s in states] for name in ("height", "angle", "vx", "roll")}
    out = {key: float(np.mean(QUANTITIES[quantity](columns))) for key, (quantity, _) in POSTURE.items()}
    named = [rules.caption(s) for s in states]
    out.update({f"share:{c}": float(np.mean([n == c for n in named])) for c in rules.captions})
    return out


def resolve_prompt(prompt: str, captions: tuple[str, ...], aliases: dict[str, str]) -> str:
    """The caption a prompt names: itself, or the caption of an alias; anything else is refused."""
    key = prompt.strip()
    if key in captions:
        return key
    if key in aliases:
        return aliases[key]
    known = ", ".join(repr(c) for c in captions)
    alias_text = f"; aliases: {', '.join(repr(a) for a in aliases)}" if aliases else ""
    raise TadpolError(f"this pocket model knows no prompt {prompt!r}; its captions: {known}{alias_text}")
