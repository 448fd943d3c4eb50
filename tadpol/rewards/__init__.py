"""Reward models: rendered frames + a text prompt -> rewards.

    spec = RewardSpec(family="tadpol", prompt="a dog walking", model="/path/tiny-sd")
    reward = build(spec)                                  # loads weights, embeds the prompt once
    r = reward.score(frames_uint8_BHW3, episode_ids, steps)   # float32 [B]

Families: tadpol, clip, stub, vid-tadpol, liv score frames; text2reward scores the env state
(`spec.input_kind == "state"`): `build(spec).score_states(states, episode_ids, steps)` with one
state dict per step (`tadpol.rewards.text2reward.read_state(env, info, action)`).

Many specs that differ only in prompt / noise level / kappa share one backbone:

    bb = load_backbone(spec_a)                           # spec_a.backbone_key == spec_b.backbone_key
    a, b = build(spec_a, bb), build(spec_b, bb)
    ra, rb = bb.score_many([(a, fa, ea, sa), (b, fb, eb, sb)])   # one batched forward
"""

from __future__ import annotations

import os

from tadpol.errors import TadpolError
from tadpol.rewards.base import Backbone, RewardModel
from tadpol.rewards.options import (
    DEFAULT_KAPPA,
    ClipOptions,
    LivOptions,
    StubOptions,
    TadpolOptions,
    Text2RewardOptions,
    VidTadpolOptions,
)
from tadpol.rewards.profiles import (
    PAPER_MODELS,
    STAND_IN_NOTE,
    cache_dir,
    default_model,
    is_stand_in,
    model_kind,
    stand_in_note,
)
from tadpol.rewards.shaping import EpisodeHistory, ShapingSpec
from tadpol.rewards.spec import FAMILIES, SCHEDULES, STATE_FAMILIES, RewardSpec
from tadpol.rewards.tiny import write_tiny_models

__all__ = [
    "Backbone", "RewardModel", "RewardSpec", "FAMILIES", "SCHEDULES", "build", "load_backbone",
    "TadpolOptions", "ClipOptions", "StubOptions", "VidTadpolOptions", "LivOptions", "Text2RewardOptions",
    "STATE_FAMILIES", "ShapingSpec", "EpisodeHistory", "DEFAULT_KAPPA",
    "PAPER_MODELS", "STAND_IN_NOTE", "default_model", "cache_dir", "model_kind", "is_stand_in", "stand_in_note",
    "write_tiny_models",
]


# Default rows per forward chunk, per family group (the service may pass its own).
# (video: frames per chunk, so a 16-frame window batch holds max_batch // 16 windows.)
DEFAULT_MAX_BATCH = {"sd": 32, "clip": 64, "stub": 4096, "video": 32, "liv": 64, "text2reward": 4096}


def load_backbone(spec: RewardSpec, max_batch: int | None = None) -> Backbone:
    """Load the weights `spec` needs (identified by spec.backbone_key), offline."""
    from tadpol.rewards.profiles import ensure_default_model

    if not isinstance(spec, RewardSpec):
        raise TadpolError(f"load_backbone needs a RewardSpec, got {type(spec).__name__}")
    group = spec.family_group
    mb = max_batch or DEFAULT_MAX_BATCH[group]
    if group == "stub":
        from tadpol.rewards.stub import StubBackbone
        return StubBackbone(mb)
    if group == "text2reward":
        from tadpol.rewards.text2reward import Text2RewardBackbone
        return Text2RewardBackbone(mb)
    ensure_default_model(spec)
    model = spec.resolved_model
    if group == "sd":
        from tadpol.rewards.pocket.model import is_pocket
        if is_pocket(model):
            # A pocket model (tadpol/rewards/pocket): pixel space, caption labels; same reward code.
            from tadpol.rewards.pocket.backbone import PocketBackbone
            return PocketBackbone.load(spec, model, max_batch or 64)
        from tadpol.rewards.tadpol_reward import StableDiffusionBackbone
        return StableDiffusionBackbone.load(spec, model, mb)
    if group == "clip":
        from tadpol.rewards.clip_reward import ClipBackbone
        return ClipBackbone.load(spec, model, mb)
    if group == "video":
        from tadpol.rewards.video_reward import VideoDiffusionBackbone
        return VideoDiffusionBackbone.load(spec, model, mb)
    if group == "liv":
        from tadpol.rewards.liv_reward import LivBackbone
        return LivBackbone.load(spec, model, mb)
    raise TadpolError(f"no backbone loader for family group {group!r}")  # FAMILIES and this disagree


def check_model_folder(spec: RewardSpec) -> None:
    """A model given as a folder that is not one gets the loaders' one-line error here, at once:
    before a command starts Ray or a reward service (which would load it only then)."""
    from tadpol.rewards import hub

    if spec.model is not None and spec.family_group in hub.MODEL_KINDS:
        hub.require_folder(os.path.expanduser(spec.model), hub.MODEL_KINDS[spec.family_group])


def build(spec: RewardSpec, backbone: Backbone | None = None) -> RewardModel:
    """A reward model for `spec`, on `backbone` if given (it must match spec.backbone_key)."""
    if not isinstance(spec, RewardSpec):
        raise TadpolError(f"build needs a RewardSpec, got {type(spec).__name__}")
    if backbone is None:
        backbone = load_backbone(spec)
    elif backbone.key != spec.backbone_key:
        raise TadpolError(f"the given backbone holds {backbone.key}, but the spec needs {spec.backbone_key}")
    return backbone.make(spec)
