"""Caption rules: the simulator state of one frame -> the caption a pocket model learns for it.

One rule set per env, and nothing else decides a caption: data collection labels frames with
`CaptionRules.caption`, the model card prints `CaptionRules.describe()`, the evaluation reads the
true caption through the same rules. A frame whose state falls between the thresholds gets no
caption (None): it is trained only as an unconditional example, so the captions stay crisp.

The state a rule reads is the root's (height z, pitch angle, forward velocity vx), which Hopper and
Walker2d both keep in qpos[1], qpos[2] and the finite difference of qpos[0]. Thresholds follow the
tasks' own health checks (Hopper: z > 0.7, |angle| < 0.2; Walker2d: 0.8 < z < 2, |angle| < 1),
loosened a little so that "falling down" means visibly fallen or tipping.
"""

from __future__ import annotations

from dataclasses import dataclass

from tadpol.errors import TadpolError, choices_error

FALLING, FORWARD, STILL, BACKWARD = "falling down", "hopping forward", "standing still", "moving backward"
FORWARD_LABEL = 1  # CaptionRules.captions[1]: the env's own forward caption


@dataclass(frozen=True)
class RootState:
    """The quantities a caption rule reads (metres, radians, metres per second)."""

    height: float
    angle: float
    vx: float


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

    def describe(self) -> list[str]:
        """The rules as lines for the model card and `tadpol models pocket` (first match wins)."""
        return [
            f"`{FALLING}`: torso height < {self.min_height} m or |torso angle| > {self.max_abs_angle} rad",
            f"`{self.forward}`: forward velocity > {self.moving_speed} m/s",
            f"`{BACKWARD}`: forward velocity < -{self.moving_speed} m/s",
            f"`{STILL}`: |forward velocity| < {self.still_speed} m/s",
            f"no caption (unconditional only): {self.still_speed} <= |forward velocity| <= {self.moving_speed} m/s",
        ]


RULES = {
    "hopper": CaptionRules(
        "hopper", FORWARD, min_height=0.75, max_abs_angle=0.5,
        aliases=(("a one-legged stick figure jumping forward over a grid floor", FORWARD),
                 ("jumping forward", FORWARD), ("hopping backward", BACKWARD))),
    "walker2d": CaptionRules(
        "walker2d", "walking forward", min_height=0.8, max_abs_angle=1.0,
        aliases=(("a stick figure walking across a grid floor", "walking forward"),
                 ("walking backward", BACKWARD))),
}


def rules_for(env: str) -> CaptionRules:
    if env not in RULES:
        raise choices_error("pocket-model env", env, list(RULES))
    return RULES[env]


def root_state(env, info: dict) -> RootState:
    """The RootState of a Hopper / Walker2d TadpolEnv after the step that returned `info` (vx: the
    env's own finite difference, info['x_velocity'])."""
    qpos = env.unwrapped.data.qpos
    return RootState(height=float(qpos[1]), angle=float(qpos[2]), vx=float(info["x_velocity"]))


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
