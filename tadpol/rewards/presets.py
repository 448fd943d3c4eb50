"""Named reward presets: a TADPol reward as one source describes it, in one word.

    tadpol score ... --reward tadpol --reward-preset authors
    tadpol train ... --reward tadpol --reward-preset paper
    sweeps:  - {label: "TADPol (authors' code)", reward: tadpol, reward_preset: authors}

A preset fixes the RewardSpec fields that define the reward's form (noise level or its range,
source-noise schedule, raw or contrastive, the contrastive form); fields given beside it (flags,
a sweep method's keys) override the preset's, so `--reward-preset authors --noise-level 300`
is the authors' reward at one fixed level. The model is never part of a preset: it is the
profile's, or `--model`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from tadpol.errors import TadpolError, choices_error

# The RewardSpec fields a preset sets (besides `options`, merged key by key).
PRESET_FIELDS = ("noise_level", "noise_level_range", "schedule", "contrastive")


@dataclass(frozen=True)
class RewardPreset:
    """The form of a TADPol reward, and where it comes from.

    source: where the values come from (shown by `--help` and in the presets' docs).
    noise_level / noise_level_range / schedule / contrastive: RewardSpec fields.
    options: TadpolOptions fields (contrastive_form, contrastive_scale).
    """

    source: str
    noise_level: int = 450
    noise_level_range: tuple[int, int] | None = None
    schedule: str = "per-episode"
    contrastive: bool = False
    options: dict = field(default_factory=dict)

    def spec_fields(self) -> dict:
        """The RewardSpec keyword arguments this preset sets."""
        out = {name: getattr(self, name) for name in PRESET_FIELDS}
        out["options"] = dict(self.options)
        return out


PRESETS = {
    "paper": RewardPreset(
        source="the paper (Text-Aware Diffusion Policies, section 3 and appendix B): each frame "
               "scored alone by a text-to-image model, reward exp(-kappa * mse), t_noise = 450, "
               "source noise redrawn once per episode. One frame is the model's property: a "
               "Stable Diffusion checkpoint, or a pocket model of the `frame` variant "
               "(`--model pocket:frame`); a `pair` pocket model sees two frames."),
    "authors": RewardPreset(
        source="the authors' released code (TADPoLe, brown-palm/tadpole): t_noise drawn once per "
               "episode uniformly from [400, 500), source noise fresh at every step, reward "
               "symlog(2000 * mean((eps_text - eps_uncond)^2)) + symlog(200 * (mse_uncond - mse_text)). "
               "contrastive_scale is left to the model: 200, the authors' number, for every Stable "
               "Diffusion checkpoint (the code's 2000 is 10 x 200); a pocket model's card names its "
               "own (1 / its median caption effect), because a small pixel model's errors differ "
               "from SD's by orders of magnitude and 200 would saturate or flatten symlog there.",
        noise_level_range=(400, 500), schedule="per-frame", contrastive=True,
        options={"contrastive_form": "authors"}),
}


def preset_named(name: str) -> RewardPreset:
    if name not in PRESETS:
        raise choices_error("reward preset", name, list(PRESETS))
    return PRESETS[name]


def with_preset(name: str | None, family: str, fields: Mapping) -> dict:
    """RewardSpec keyword arguments: the preset's fields (none for name None) under the `fields`
    given (given ones win; options merged key by key). A fixed `noise_level` given beside a
    preset's range replaces the range; a range given without a level reports its middle level."""
    fields = dict(fields)
    out: dict = {}
    if name is not None:
        from tadpol.rewards.spec import DIFFUSION_FAMILIES

        preset = preset_named(name)
        if family not in DIFFUSION_FAMILIES:
            raise TadpolError(f"the reward preset {name!r} is a TADPol preset (tadpol, vid-tadpol); "
                              f"the {family!r} reward has none")
        out = preset.spec_fields()
        if "noise_level" in fields and "noise_level_range" not in fields:
            out["noise_level_range"] = None
    given_range = fields.get("noise_level_range")
    if isinstance(given_range, (list, tuple)) and len(given_range) == 2 and "noise_level" not in fields \
            and all(isinstance(v, int) for v in given_range):  # RewardSpec refuses anything else
        out["noise_level"] = (given_range[0] + given_range[1]) // 2
    options = {**out.pop("options", {}), **dict(fields.pop("options", None) or {})}
    out.update(fields)
    out["options"] = options
    return out
