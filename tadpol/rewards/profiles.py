"""Default models per profile, and telling real models from stand-ins.

  paper: the paper's checkpoints (hub ids; present only where the hub cache has them)
  local: the tiny models, written on first use under $TADPOL_CACHE (default ~/.cache/tadpol)

Stub and tiny models know nothing about what a prompt means; `stand_in_note` is the sentence that
every csv, table, plot and caption made with one carries.
"""

from __future__ import annotations

import os
from pathlib import Path

from tadpol.errors import choices_error
from tadpol.rewards.spec import FAMILIES, PROFILES, RewardSpec
from tadpol.rewards.tiny import TINY_FOR_FAMILY, read_marker, write_tiny_model

PAPER_MODELS = {
    # The paper's text-to-image model (section 4; the authors' later code names the same one).
    "tadpol": "stabilityai/stable-diffusion-2-1-base",
    # The CLIP of VLM-RM's paper runs, OpenCLIP ViT-bigG-14 laion2b_s39b_b160k, by its hub
    # repository (open_clip's hf-hub: form): the repository's open_clip_config.json carries the
    # architecture, so the lookup reads it from the files (tadpol.rewards.stand_ins says why).
    "clip": "hf-hub:laion/CLIP-ViT-bigG-14-laion2B-39B-b160k",
    # Vid-TADPol's VideoFusion checkpoint: ModelScope's text-to-video model by the VideoFusion
    # authors, in diffusers' layout (unet/ is a UNet3DConditionModel).
    "vid-tadpol": "damo-vilab/text-to-video-ms-1.7b",
    # LIV's published checkpoint (model.pt + config.yaml): CLIP RN50 fine-tuned on EpicKitchens.
    "liv": "jasonyma/LIV",
}

STAND_IN_NOTE = "stub/tiny models: tests the pipeline, not the paper"

# For a pocket model (tadpol/rewards/pocket): trained here, it knows its few captions, nothing else.
POCKET_NOTE = ("pocket model: a small diffusion model trained here on rendered frames with rule-made "
               "captions, not Stable Diffusion: the method in miniature, not the paper's numbers")

# For stand-in weights at a paper id (tadpol/rewards/stand_ins.py): the paper's code path rehearsed.
STAND_IN_WEIGHTS_NOTE = ("stand-in weights: tiny untrained models saved at the paper's model ids, "
                         "rehearsing the paper profile's code path, not its numbers")

# For a text2reward function written here by hand (no language model configured).
TEXT2REWARD_STAND_IN_NOTE = ("text2reward: hand-written stand-in reward function, not written by a "
                             "language model: tests the pipeline, not the paper")

TINY_SEED = 0


def cache_dir() -> Path:
    return Path(os.environ.get("TADPOL_CACHE") or "~/.cache/tadpol").expanduser()


def tiny_dir(cache: str | os.PathLike | None = None) -> Path:
    """Where the 'local' profile keeps its tiny models (seed TINY_SEED), under `cache` (default
    the TADPOL_CACHE folder)."""
    return (Path(cache) if cache is not None else cache_dir()) / "tiny-models"


def default_model(family: str, profile: str) -> str | None:
    """The model id or folder a spec with model=None uses (None for the stub: it needs none).

    For 'local' this only names the folder; `ensure_default_model` writes it.
    """
    if family not in FAMILIES:
        raise choices_error("reward family", family, FAMILIES)
    if profile not in PROFILES:
        raise choices_error("profile", profile, PROFILES)
    if family in ("stub", "text2reward"):
        return None  # no weights (text2reward's "model" is its reward-code file, see text2reward/)
    if profile == "paper":
        return PAPER_MODELS[family]
    return str(tiny_dir() / TINY_FOR_FAMILY[family])


def ensure_default_model(spec: RewardSpec) -> None:
    """Write the tiny model a 'local' spec defaults to, if it is not there yet (atomic; safe to race)."""
    if spec.model is None and spec.profile == "local" and spec.family in TINY_FOR_FAMILY:
        write_tiny_model(TINY_FOR_FAMILY[spec.family], tiny_dir(), seed=TINY_SEED)


def model_kind(spec: RewardSpec) -> str:
    """'stub', 'tiny' (a folder written by tadpol.rewards.tiny, or any with its marker), 'random',
    'pocket' (trained here, tadpol/rewards/pocket), 'stand-in' (a tiny model at a paper id,
    tadpol/rewards/stand_ins), 'pretrained'; for text2reward 'generated' (written by a language
    model) or 'stand-in' (by hand)."""
    if spec.family == "stub":
        return "stub"
    if spec.family == "text2reward":
        from tadpol.rewards.text2reward import provenance
        return provenance(spec)
    from tadpol.rewards.pocket.model import is_pocket
    if spec.family == "tadpol" and is_pocket(spec.resolved_model):
        return "pocket"
    marker = read_marker(spec.resolved_model)
    if marker is not None:
        return marker.get("kind", "tiny")
    if spec.model is None and spec.profile == "local":
        return "tiny"
    return "pretrained"


def is_stand_in(spec: RewardSpec) -> bool:
    """True for stub, tiny or untrained models and hand-written text2reward functions: their
    numbers are not the paper's method."""
    return model_kind(spec) not in ("pretrained", "generated")


def stand_in_note(spec: RewardSpec) -> str | None:
    if not is_stand_in(spec):
        return None
    if spec.family == "text2reward":
        from tadpol.rewards.text2reward import variant_note
        note = variant_note(spec)
        return TEXT2REWARD_STAND_IN_NOTE + (f"; {note}" if note else "")
    kind = model_kind(spec)
    if kind == "stand-in":
        return STAND_IN_WEIGHTS_NOTE
    return POCKET_NOTE if kind == "pocket" else STAND_IN_NOTE


def describe_model(spec: RewardSpec | None) -> str:
    """A short name of what a spec scores with, for tables: 'ground truth', 'stub', 'tiny tiny-sd
    (untrained)', 'pocket hopper-pair (trained here, sha256 1a2b3c4d)', 'stabilityai/...'."""
    if spec is None:
        return "ground truth"
    kind = model_kind(spec)
    name = Path(spec.resolved_model).name if spec.resolved_model and os.path.isdir(spec.resolved_model) \
        else spec.resolved_model
    if kind == "stub":
        return "stub (no model)"
    if kind == "pocket":
        from tadpol.rewards.pocket.model import read_info
        info = read_info(spec.resolved_model)
        return f"pocket {name} (trained here, weights sha256 {info.weights_sha256[:8]}, camera {info.camera})"
    if kind in ("tiny", "random"):
        return f"{kind} {name} (untrained)"
    if spec.family == "text2reward":
        from tadpol.rewards.options import parse_options
        variant = parse_options("text2reward", spec.options).variant
        return f"text2reward ({kind}" + ("" if variant == "default" else f", {variant}") + ")"
    if kind == "stand-in":
        return f"stand-in at {name} ({read_marker(spec.resolved_model)['architecture']}, untrained)"
    return str(name)


def describe_reward_form(spec: RewardSpec | None) -> str | None:
    """For a diffusion reward, its noise and the form it pays, with where its constant comes from:
    the paper's exp(-kappa * mse) with the kappa that ran (the spec's, the model's card or marker,
    or the default reasoned in tadpol.rewards.options), or a contrastive form; None for
    every other family."""
    from tadpol.rewards.spec import DIFFUSION_FAMILIES

    if spec is None or spec.family not in DIFFUSION_FAMILIES:
        return None
    low_high = spec.noise_level_range
    noise = (f"t drawn per episode in [{low_high[0]}, {low_high[1]})" if low_high
             else f"t = {spec.noise_level}") + f", source noise {spec.schedule}"
    return f"{noise}; {_form(spec)}"


def _contrastive_scale(spec: RewardSpec) -> str:
    if spec.options.get("contrastive_scale") is not None:
        return f"{spec.options['contrastive_scale']:g} (set by the sweep)"
    if model_kind(spec) == "pocket":
        from tadpol.rewards.pocket.model import read_info

        return (f"{read_info(spec.resolved_model).default_contrastive_scale:g} (the pocket model's card: "
                "1 / its median caption effect)")
    from tadpol.rewards.options import DEFAULT_CONTRASTIVE_SCALE

    return f"{DEFAULT_CONTRASTIVE_SCALE:g} (the authors' later code's)"


def _form(spec: RewardSpec) -> str:
    if spec.contrastive:
        form = spec.options.get("contrastive_form", "symlog")
        return (f"contrastive ({form}: how much the prompt lowers the error beyond the empty prompt), "
                f"no kappa; scale {_contrastive_scale(spec)}")
    if spec.kappa is not None:
        return f"exp(-kappa * mse), kappa {spec.kappa:g} (set by the sweep)"
    kind = model_kind(spec)
    if kind == "pocket":
        from tadpol.rewards.pocket.model import read_info

        kappa = read_info(spec.resolved_model).default_kappa
        return (f"exp(-kappa * mse), kappa {kappa:g} (the pocket model's card: 1 / its median "
                "denoising error on its training frames at t = 450)")
    from tadpol.rewards.options import DEFAULT_KAPPA

    marker = read_marker(spec.resolved_model) if spec.resolved_model else None
    if marker is not None and "default_kappa" in marker:
        return (f"exp(-kappa * mse), kappa {marker['default_kappa']:g} (the {kind} model's marker: an "
                "untrained UNet's error is ~1)")
    return (f"exp(-kappa * mse), kappa {DEFAULT_KAPPA:g}: the paper gives none; reasoned, not "
            "measured, as 1 / the typical error of Stable Diffusion at t = 450 "
            "(tadpol/rewards/options.py); `tadpol score --reward tadpol` on real frames prints "
            "the median error and the kappa it implies")
