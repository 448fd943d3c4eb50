"""The reward spec: everything that defines one reward stream, validated, hashable, JSON-able.

A spec is what a trial hands to the reward service with every request, so it must survive a
round-trip through JSON and be usable as a dict key. `backbone_key` separates what needs its own
weights in memory (family group, model, dtype, device) from what is cheap per request (prompt,
noise level, kappa, ...), so a sweep over prompts and noise levels loads each model once.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from tadpol.errors import TadpolError, choices_error

# The reward families a spec may name:
#   tadpol      the paper's text-to-image diffusion reward (Stable Diffusion)
#   clip        CLIP-SimPol (open_clip cosine similarity)
#   stub        a cheap deterministic function of the pixels (no model; plumbing tests)
#   vid-tadpol  the paper's text-to-video diffusion reward (ModelScope / VideoFusion), per frame
#   liv         LIV's fine-tuned CLIP RN50 value (cosine similarity, or its potential difference)
#   text2reward a dense reward function written by a language model; it scores the env STATE
FAMILIES = ("tadpol", "clip", "stub", "vid-tadpol", "liv", "text2reward")

# Which loaded weights a family scores with: families in one group share one backbone.
FAMILY_GROUPS = {"tadpol": "sd", "clip": "clip", "stub": "stub", "vid-tadpol": "video", "liv": "liv",
                 "text2reward": "text2reward"}

# Groups that load no weights (no model id; their backbone key is just the group).
WEIGHTLESS_GROUPS = ("stub", "text2reward")

# Families whose reward is exp(-kappa * mse) of a diffusion model's error (kappa, contrastive).
DIFFUSION_FAMILIES = ("tadpol", "vid-tadpol")

# Families that score the env's state (one dict per step), not rendered frames: their reward
# models have `needs == "state"` and a `score_states(states, episode_ids, steps)` method instead of
# a working `score(frames, ...)`. See tadpol/rewards/text2reward/__init__.py.
STATE_FAMILIES = ("text2reward",)

SCHEDULES = ("per-episode", "global", "per-frame")
DTYPES = ("auto", "float32", "float16", "bfloat16")
PROFILES = ("paper", "local")

# Diffusion timesteps run 0..999 (1000 training steps); the paper uses 450. 0 (no noise: the
# error says nothing about the prompt) and 1000 (out of range) are rejected.
NOISE_LEVEL_MIN, NOISE_LEVEL_MAX = 1, 999


class FrozenOptions(Mapping):
    """An immutable, hashable str -> value mapping (lists become tuples, dicts nest frozen)."""

    __slots__ = ("_items",)

    def __init__(self, data: Mapping | None = None, **kwargs: Any):
        merged = dict(data or {}, **kwargs)
        for key in merged:
            if not isinstance(key, str):
                raise TadpolError(f"reward option names must be strings, got {key!r}")
        self._items = tuple(sorted((k, _freeze(v)) for k, v in merged.items()))

    def __getitem__(self, key: str) -> Any:
        for k, v in self._items:
            if k == key:
                return v
        raise KeyError(key)

    def __iter__(self) -> Iterator[str]:
        return (k for k, _ in self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __hash__(self) -> int:
        return hash(self._items)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, FrozenOptions):
            return self._items == other._items
        if isinstance(other, Mapping):
            return dict(self) == {k: _freeze(v) for k, v in other.items()}
        return NotImplemented

    def __repr__(self) -> str:
        return f"FrozenOptions({dict(self._items)!r})"

    def to_json(self) -> dict:
        return {k: _thaw(v) for k, v in self._items}


def _freeze(value: Any) -> Any:
    if isinstance(value, FrozenOptions):
        return value
    if isinstance(value, Mapping):
        return FrozenOptions(value)
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    raise TadpolError("reward option values must be JSON-like (str, number, bool, list, dict), "
                      f"got {type(value).__name__}")


def _thaw(value: Any) -> Any:
    if isinstance(value, FrozenOptions):
        return value.to_json()
    if isinstance(value, tuple):
        return [_thaw(v) for v in value]
    return value


@dataclass(frozen=True)
class RewardSpec:
    """One reward stream: a family, a prompt and the hyperparameters fixed at construction.
    Each field's string below is its command-line flag's help too (`tadpol.fields`)."""

    family: str
    """reward family (FAMILIES)"""
    prompt: str
    """the text prompt the frames are scored against"""
    model: str | None = None
    """hub id or local folder of the reward model; None: the profile's default for the family
    ('paper': the paper's checkpoints; 'local': the tiny models written under TADPOL_CACHE)"""
    noise_level: int = 450
    """t_noise, the diffusion timestep of the added noise (1..999; the paper's 450)"""
    schedule: str = "per-episode"
    """when the source noise eps_0 is redrawn: per-episode (the paper), global or per-frame"""
    kappa: float | None = None
    """reward temperature in exp(-kappa * mse); None: the model's default"""
    resolution: int | None = None
    """square side frames are resized to; None: the model's native size"""
    dtype: str = "auto"
    """auto, float32, float16 or bfloat16 (auto: float16 on CUDA, float32 on CPU)"""
    device: str = "auto"
    """auto, cpu, cuda or cuda:N (auto: the first CUDA device when there is one)"""
    seed: int = 0
    """keys the source noise together with episode ids and steps"""
    contrastive: bool = False
    """TADPol / Vid-TADPol: reward how much the prompt helps beyond the empty prompt"""
    profile: str = "local"
    """default models: local (stub and tiny models, written on first use) or paper (the paper's
    checkpoints)"""
    options: FrozenOptions = field(default_factory=FrozenOptions)
    """family-specific options (see each family's options dataclass)"""
    # Last, and left out of to_dict() while None: the specs (and run settings) written before it
    # existed keep their identity.
    noise_level_range: tuple[int, int] | None = None
    """draw t_noise once per episode, uniformly from the integers LOW..HIGH-1 (the authors'
    released code: 400 500), keyed by (seed, episode id) like the source noise; noise_level must
    lie in the range (it is the level reported where one number is shown). None: noise_level"""

    def __post_init__(self):
        # Frozen dataclass: normalise through object.__setattr__ before validating.
        if isinstance(self.noise_level_range, list):  # from JSON
            object.__setattr__(self, "noise_level_range", tuple(self.noise_level_range))
        if not isinstance(self.options, FrozenOptions):
            if not isinstance(self.options, Mapping):
                raise TadpolError(f"reward options must be a mapping, got {type(self.options).__name__}")
            object.__setattr__(self, "options", FrozenOptions(self.options))
        self.validate()

    def validate(self) -> None:
        if self.family not in FAMILIES:
            raise choices_error("reward family", self.family, FAMILIES)
        if not isinstance(self.prompt, str) or not self.prompt.strip():
            raise TadpolError("the reward prompt is empty; give a text prompt such as 'a dog walking'")
        if self.model is not None and (not isinstance(self.model, str) or not self.model.strip()):
            raise TadpolError("the reward model is empty; give a hub id or a local folder, "
                              "or leave it unset for the profile default")
        _check_int("noise level", self.noise_level)
        if not NOISE_LEVEL_MIN <= self.noise_level <= NOISE_LEVEL_MAX:
            raise TadpolError(
                f"noise level {self.noise_level} is out of range; use {NOISE_LEVEL_MIN}..{NOISE_LEVEL_MAX} "
                "(a diffusion timestep of 1000; the paper uses 450)")
        if self.noise_level_range is not None:
            self._check_noise_level_range()
        if self.schedule not in SCHEDULES:
            raise choices_error("noise schedule", self.schedule, SCHEDULES)
        if self.kappa is not None:
            if isinstance(self.kappa, bool) or not isinstance(self.kappa, (int, float)) or not self.kappa > 0 \
                    or self.kappa != self.kappa or self.kappa == float("inf"):
                raise TadpolError(f"kappa must be a positive finite number, got {self.kappa!r}")
            if self.family not in DIFFUSION_FAMILIES:
                raise TadpolError(f"kappa is a TADPol option (tadpol, vid-tadpol); the {self.family!r} family has none")
        if self.resolution is not None:
            _check_int("resolution", self.resolution)
            if not 8 <= self.resolution <= 4096:
                raise TadpolError(f"resolution {self.resolution} is out of range; use 8..4096 pixels")
        if self.dtype not in DTYPES:
            raise choices_error("dtype", self.dtype, DTYPES)
        if not isinstance(self.device, str) or not (
                self.device in ("auto", "cpu", "cuda") or self.device.startswith("cuda:")):
            raise TadpolError(f"unknown device {self.device!r}; use auto, cpu, cuda or cuda:N")
        _check_int("seed", self.seed)
        if not isinstance(self.contrastive, bool):
            raise TadpolError(f"contrastive must be true or false, got {self.contrastive!r}")
        if self.contrastive and self.family not in DIFFUSION_FAMILIES:
            raise TadpolError("contrastive scoring is a TADPol option (tadpol, vid-tadpol); "
                              f"the {self.family!r} family has none")
        if self.contrastive and self.kappa is not None:
            raise TadpolError("kappa has no effect with contrastive=True (the reward is an error "
                              "difference); leave it unset")
        if self.profile not in PROFILES:
            raise choices_error("profile", self.profile, PROFILES)
        # Family options are checked by the family's options dataclass (unknown keys rejected).
        from tadpol.rewards.options import parse_options
        parse_options(self.family, self.options)

    def _check_noise_level_range(self) -> None:
        bounds = self.noise_level_range
        if not isinstance(bounds, tuple) or len(bounds) != 2:
            raise TadpolError(f"noise level range must be two integers (low, high), got {bounds!r}")
        low, high = bounds
        _check_int("noise level range low", low)
        _check_int("noise level range high", high)
        if not NOISE_LEVEL_MIN <= low < high <= NOISE_LEVEL_MAX + 1:
            raise TadpolError(f"noise level range [{low}, {high}) is empty or out of range; use "
                              f"{NOISE_LEVEL_MIN} <= low < high <= {NOISE_LEVEL_MAX + 1} "
                              "(the authors' code: [400, 500))")
        if not low <= self.noise_level < high:
            raise TadpolError(f"noise level {self.noise_level} lies outside the noise level range [{low}, {high}); "
                              "give a level inside it (the one reported where one number is shown)")
        if self.family not in DIFFUSION_FAMILIES:
            raise TadpolError("a noise level range is a TADPol option (tadpol, vid-tadpol); "
                              f"the {self.family!r} family has none")

    # --- serialisation -------------------------------------------------------------------------

    def to_dict(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["options"] = self.options.to_json()
        if self.noise_level_range is None:
            del out["noise_level_range"]
        else:
            out["noise_level_range"] = list(self.noise_level_range)
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, data: Mapping) -> RewardSpec:
        if not isinstance(data, Mapping):
            raise TadpolError(f"a reward spec must be a mapping, got {type(data).__name__}")
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise TadpolError(f"unknown reward spec field(s) {', '.join(map(repr, unknown))}; "
                              f"known: {', '.join(names)}")
        missing = [n for n in ("family", "prompt") if n not in data]
        if missing:
            raise TadpolError(f"reward spec is missing {', '.join(missing)}")
        return cls(**dict(data))

    def replace(self, **changes: Any) -> RewardSpec:
        return dataclasses.replace(self, **changes)

    # --- identity of the weights ---------------------------------------------------------------

    @property
    def family_group(self) -> str:
        return FAMILY_GROUPS[self.family]

    @property
    def input_kind(self) -> str:
        """'frames' (uint8 [B, H, W, 3] to `score`) or 'state' (per-step state dicts to `score_states`)."""
        return "state" if self.family in STATE_FAMILIES else "frames"

    @property
    def resolved_device(self) -> str:
        if self.device != "auto":
            return self.device
        import torch
        return "cuda:0" if torch.cuda.is_available() else "cpu"

    @property
    def resolved_dtype(self) -> str:
        if self.dtype != "auto":
            return self.dtype
        return "float16" if self.resolved_device.startswith("cuda") else "float32"

    @property
    def resolved_model(self) -> str | None:
        """The hub id or absolute local folder that will be loaded (None for the stub and text2reward)."""
        if self.family_group in WEIGHTLESS_GROUPS:
            return None
        if self.model is not None:
            expanded = os.path.expanduser(self.model)
            # A path that exists is a folder; anything else is a hub id (looked up offline).
            return os.path.abspath(expanded) if os.path.exists(expanded) else self.model
        from tadpol.rewards.profiles import default_model
        return default_model(self.family, self.profile)

    @property
    def model_identity(self) -> str:
        """What names the model's weights alike in every process: a pocket model by its weights'
        hash (its folder's absolute path differs between the nodes of a cluster, each of which
        unpacks the job's working dir where it likes), anything else by its hub id or path."""
        from tadpol.rewards.pocket.model import is_pocket, read_info

        model = self.resolved_model
        if model is not None and is_pocket(model):
            return f"pocket:{read_info(model).weights_sha256}"
        return str(model)

    @property
    def backbone_key(self) -> tuple:
        """Identity of the loaded WEIGHTS: specs with equal keys share one backbone."""
        if self.family_group in WEIGHTLESS_GROUPS:
            return (self.family_group,)
        return (self.family_group, self.model_identity, self.resolved_dtype, self.resolved_device)


def _check_int(what: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TadpolError(f"{what} must be an integer, got {value!r}")
