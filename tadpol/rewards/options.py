"""Family-specific reward options: one typed dataclass per family, parsed from `RewardSpec.options`.

The spec carries options as a plain frozen mapping (JSON-able, hashable); each family reads them
through its dataclass here, which fills defaults and rejects unknown names and bad values.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

from tadpol.errors import TadpolError, choices_error

# The tadpol family's defaults: here, without torch, so that a table can say which form a reward
# paid without loading the reward (tadpol.rewards.tadpol_reward uses them).
#
# kappa: the paper gives none. The reward's sensitivity to the error, |dr/dmse| = kappa *
# exp(-kappa * mse), is largest at kappa = 1 / mse for a given mse, so kappa should be the inverse
# of the typical error of the default model on rendered frames (the reward then sits near
# e^-1 = 0.37 and moves most per unit of error). For Stable Diffusion epsilon prediction at
# mid-range timesteps such as 450, the per-element MSE of a well-trained model is on the order of
# 0.1 (SD's training loss, an average over timesteps, is ~0.1-0.15; for comparison, predicting
# zero gives 1.0). Hence kappa = 10. This is reasoned, not measured (it needs the real weights):
# `tadpol_reward.kappa_for_typical_mse(median mse on real frames)` re-derives it, and kappa is a
# spec field to sweep.
# A model folder may name its own default (the tiny models' marker says 1.0: a random UNet's error
# is ~1, and exp(-10) would flatten every reward to ~0).
DEFAULT_KAPPA = 10.0
# The contrastive forms' scale when a spec gives none and the model has no calibrated one of its
# own: the authors' later code multiplies the error difference by 200.
DEFAULT_CONTRASTIVE_SCALE = 200.0

CONTRASTIVE_FORMS = ("symlog", "raw", "authors", "sigmoid")


@dataclass(frozen=True)
class TadpolOptions:
    """Options of the 'tadpol' family.

    contrastive_form (used when the spec says contrastive=True), with d = mse_uncond - mse_cond,
    how much the prompt lowers the denoiser's error beyond the empty prompt:
      'symlog'  (default): symlog(contrastive_scale * d). The authors' later code uses this term
                 with scale 200; symlog keeps the sign and tames rare large values.
      'raw':     d itself, unscaled.
      'authors': the authors' later code's full sum,
                 symlog(10 * contrastive_scale * mean((eps_c - eps_u)^2)) + symlog(contrastive_scale * d),
                 whose first term also rewards frames where the prompt changes the prediction at all.
      'sigmoid': 1 / (1 + exp(-contrastive_scale * d)), in (0, 1) like the paper's reward and 0.5
                 where the prompt neither helps nor hurts. The signed forms above pay less than
                 nothing on most frames of an untrained policy, so on a task that ends when the
                 agent falls (Hopper, Walker2d) ending the episode early is their best return; a
                 positive reward never makes dying pay. Scale ~ 1 / the typical |d| of the model.
    contrastive_scale: None (default) = the model's own: 200 (the authors' scale) for Stable
      Diffusion checkpoints; a pocket model's card gives 1 / its median |d| on its training frames.
    """

    contrastive_form: str = "symlog"
    contrastive_scale: float | None = None

    def __post_init__(self):
        if self.contrastive_form not in CONTRASTIVE_FORMS:
            raise choices_error("contrastive form", self.contrastive_form, CONTRASTIVE_FORMS)
        if self.contrastive_scale is not None:
            _check_positive("contrastive_scale", self.contrastive_scale)


@dataclass(frozen=True)
class ClipOptions:
    """Options of the 'clip' family (VLM-RM's baseline projection, off by default).

    baseline_prompts: prompts describing the 'neutral' scene (e.g. 'a humanoid robot'); their mean
      embedding b and the goal embedding g define the direction d = g - b.
    alpha: 0 = plain cosine similarity (the paper's CLIP-SimPol); 1 = only the component of the
      image embedding along d counts. Needs baseline_prompts when > 0.
    """

    baseline_prompts: tuple[str, ...] = ()
    alpha: float = 0.0

    def __post_init__(self):
        if isinstance(self.baseline_prompts, str):
            object.__setattr__(self, "baseline_prompts", (self.baseline_prompts,))
        prompts = tuple(self.baseline_prompts)
        object.__setattr__(self, "baseline_prompts", prompts)
        if any(not isinstance(p, str) or not p.strip() for p in prompts):
            raise TadpolError("clip baseline prompts must be non-empty strings")
        if isinstance(self.alpha, bool) or not isinstance(self.alpha, (int, float)) or not 0.0 <= self.alpha <= 1.0:
            raise TadpolError(f"clip alpha must be a number in [0, 1], got {self.alpha!r}")
        if self.alpha > 0 and not prompts:
            raise TadpolError("clip alpha > 0 needs baseline_prompts "
                              "(the VLM-RM projection direction is goal - baseline)")


@dataclass(frozen=True)
class StubOptions:
    """The 'stub' family has no options."""


@dataclass(frozen=True)
class VidTadpolOptions(TadpolOptions):
    """Options of the 'vid-tadpol' family (plus TADPol's contrastive_form / contrastive_scale).

    clip_length: frames per 3-D UNet window; None = the model's (16 for ModelScope, the number its
      pipeline generates; a tiny model's folder names its own).
    stride: frames between window starts; None = clip_length (non-overlapping windows). Must not
      exceed clip_length (every step must lie in some window). Overlapping windows average the
      frame's denoising error before the reward is taken.
    videofusion_base: None (default) = the spec's noise schedule applied per frame (per-episode: one
      eps_0 per episode, broadcast over every frame of it; global: one for the run; per-frame: fresh
      every step, what the paper's Vid-TADPol does). A number lambda in [0, 1] = VideoFusion's
      decomposed noise eps_t = sqrt(lambda) * b + sqrt(1 - lambda) * r_t, with the base b keyed by
      the schedule (per-episode or global) and the residual r_t fresh every step.
    """

    clip_length: int | None = None
    stride: int | None = None
    videofusion_base: float | None = None

    def __post_init__(self):
        super().__post_init__()
        for name in ("clip_length", "stride"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise TadpolError(f"vid-tadpol {name} must be an integer >= 1, got {value!r}")
        if self.clip_length is not None and self.stride is not None and self.stride > self.clip_length:
            raise TadpolError(f"vid-tadpol stride {self.stride} exceeds clip_length {self.clip_length}: "
                              "steps between windows would get no reward")
        lam = self.videofusion_base
        if lam is not None and (isinstance(lam, bool) or not isinstance(lam, (int, float)) or not 0.0 <= lam <= 1.0):
            raise TadpolError(f"vid-tadpol videofusion_base must be a number in [0, 1], got {lam!r}")


@dataclass(frozen=True)
class LivOptions:
    """Options of the 'liv' family.

    potential: False (default) = LIV's value V(o_{t+1}) = cos(image(o_{t+1}), text(prompt)), what
      LIV calls its reward. True = the potential difference V(o_{t+1}) - V(o_t), with o_t the frame
      of the previous step of the same episode in the same request; where that row is absent (the
      first step of an episode, or a fragment that starts mid-episode) the difference is 0.
    """

    potential: bool = False

    def __post_init__(self):
        if not isinstance(self.potential, bool):
            raise TadpolError(f"liv potential must be true or false, got {self.potential!r}")


# The checked-in Text2Reward functions an (env, prompt) may have (generated/index.json's 'variant').
TEXT2REWARD_VARIANTS = ("default", "oracle-like")


@dataclass(frozen=True)
class Text2RewardOptions:
    """Options of the 'text2reward' family (it scores the env state; see tadpol.rewards.text2reward).

    env: the env whose state the function reads ('hopper', 'walker2d', 'inverted-double-pendulum',
      'dog' or any 'dog-TASK'); stored as its state-description name. None: from the code file's
      header, or the command's --env.
    code_file: a generated reward function (`--reward-code FILE`); None = the checked-in one for
      (env, prompt) in tadpol/rewards/text2reward/generated/.
    time_limit_s: wall-clock limit per call of the function (the sandbox stops it there).
    variant: which checked-in function for (env, prompt): 'default' (written from what the paper's
      template gives a language model: the state description and the prompt) or 'oracle-like'
      (restates the env's own reward, where one is checked in: a baseline that knows the ground truth).
    """

    env: str | None = None
    code_file: str | None = None
    time_limit_s: float = 0.25
    variant: str = "default"

    def __post_init__(self):
        if self.env is not None:
            from tadpol.rewards.text2reward.descriptions import env_kind
            object.__setattr__(self, "env", env_kind(self.env))
        if self.code_file is not None and (not isinstance(self.code_file, str) or not self.code_file.strip()):
            raise TadpolError(f"text2reward code_file must be a file path, got {self.code_file!r}")
        _check_positive("text2reward time_limit_s", self.time_limit_s)
        if self.variant not in TEXT2REWARD_VARIANTS:
            raise choices_error("text2reward variant", self.variant, TEXT2REWARD_VARIANTS)
        if self.code_file is not None and self.variant != "default":
            raise TadpolError("text2reward variant picks a checked-in function; give it or code_file, not both")


OPTION_TYPES = {"tadpol": TadpolOptions, "clip": ClipOptions, "stub": StubOptions,
                "vid-tadpol": VidTadpolOptions, "liv": LivOptions, "text2reward": Text2RewardOptions}


def parse_options(family: str, options: Mapping):
    """The family's options dataclass from a spec's options mapping; unknown names are rejected."""
    cls = OPTION_TYPES[family]
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(options) - set(known))
    if unknown:
        listed = ", ".join(known) if known else "none"
        raise TadpolError(f"unknown {family} reward option(s) {', '.join(map(repr, unknown))}; known: {listed}")
    return cls(**dict(options))


def _check_positive(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or value == float("inf"):
        raise TadpolError(f"{name} must be a positive finite number, got {value!r}")
