"""Family-specific reward options: one typed dataclass per family, parsed from `RewardSpec.options`.

The spec carries options as a plain frozen mapping (JSON-able, hashable); each family reads them
through its dataclass here, which fills defaults and rejects unknown names and bad values.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

from tadpol.errors import TadpolError, choices_error

CONTRASTIVE_FORMS = ("symlog", "raw", "authors")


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
    """

    contrastive_form: str = "symlog"
    contrastive_scale: float = 200.0

    def __post_init__(self):
        if self.contrastive_form not in CONTRASTIVE_FORMS:
            raise choices_error("contrastive form", self.contrastive_form, CONTRASTIVE_FORMS)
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
            raise TadpolError("clip alpha > 0 needs baseline_prompts (the VLM-RM projection direction is goal - baseline)")


@dataclass(frozen=True)
class StubOptions:
    """The 'stub' family has no options."""


OPTION_TYPES = {"tadpol": TadpolOptions, "clip": ClipOptions, "stub": StubOptions}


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
