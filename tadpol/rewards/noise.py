"""Source noise eps_0 as a pure function of its key: same key, same noise, in any process.

The paper redraws eps_0 once per episode. Here "redraw" means "derive from a different key", so a
restarted reward service, a relabelling job and a test all reproduce the exact noise a reward was
computed with, without any random state to carry around:

  per-episode: key (seed, episode_id)          one eps_0 per episode (the paper's default)
  global:      key (seed)                      one eps_0 for the whole run
  per-frame:   key (seed, episode_id, step)    a fresh eps_0 every step

The noise LEVEL t may be drawn too (a spec's noise_level_range, the authors' released code):
once per episode, uniformly from [low, high), from its own key (seed, episode_id), so it is as
reproducible as eps_0 and independent of it (`noise_levels`).

Episode ids and steps are integers (any integer dtype, 64-bit included; callers with string episode
names hash them to an int first). The key is hashed with SHA-256 (Python's hash() is salted per
process) into a torch.Generator seed; the noise is drawn on the CPU in float32 (CPU draws are the
same on every machine), then moved to the model's device and dtype by the caller.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from tadpol.errors import TadpolError, choices_error
from tadpol.rewards.spec import SCHEDULES

if TYPE_CHECKING:  # annotations only; torch is imported where it is used (tadpol.cli says why)
    import torch

# Bump when the derivation changes, so old and new noise can never be silently mixed.
_NOISE_VERSION = "tadpol-noise-v1"


def noise_key(seed: int, schedule: str, episode_id: int, step: int) -> tuple:
    """The part of (seed, episode_id, step) that the schedule keeps."""
    if schedule == "per-episode":
        return (schedule, int(seed), int(episode_id))
    if schedule == "global":
        return (schedule, int(seed))
    if schedule == "per-frame":
        return (schedule, int(seed), int(episode_id), int(step))
    raise choices_error("noise schedule", schedule, SCHEDULES)


def generator_seed(key: tuple, shape: Sequence[int]) -> int:
    """A stable 63-bit seed from a noise key and the noise shape (decimal text -> SHA-256)."""
    text = "|".join([_NOISE_VERSION, *map(str, key), "x".join(map(str, shape))])
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") & (2**63 - 1)


def draw(key: tuple, shape: Sequence[int]) -> torch.Tensor:
    """Standard normal float32 CPU tensor of `shape` for one key."""
    import torch

    gen = torch.Generator(device="cpu").manual_seed(generator_seed(key, shape))
    return torch.randn(tuple(shape), generator=gen, dtype=torch.float32)


def source_noise(seed: int, schedule: str, episode_ids, steps, shape: Sequence[int]) -> torch.Tensor:
    """eps_0 for each row: float32 CPU tensor [B, *shape]; rows with equal keys get equal noise."""
    import torch

    episode_ids, steps = as_keys(episode_ids, steps)
    cache: dict[tuple, torch.Tensor] = {}
    rows = []
    for ep, st in zip(episode_ids.tolist(), steps.tolist()):
        key = noise_key(seed, schedule, ep, st)
        if key not in cache:
            cache[key] = draw(key, shape)
        rows.append(cache[key])
    return torch.stack(rows) if rows else torch.empty((0, *shape))


def noise_levels(spec, episode_ids) -> np.ndarray:
    """The diffusion timestep t of each row (int64 [B]) under a RewardSpec: its noise_level, or
    with a noise_level_range a level drawn per episode from [low, high): SHA-256 of the key
    (seed, episode id, range) taken modulo the range's width (the bias of a 63-bit value modulo
    a width under 1000 is below 1e-15). A pure function of each row's own key: batch-invariant."""
    episode_ids = np.asarray(episode_ids)
    if spec.noise_level_range is None:
        return np.full(len(episode_ids), spec.noise_level, np.int64)
    low, high = spec.noise_level_range
    cache: dict[int, int] = {}
    out = np.empty(len(episode_ids), np.int64)
    for row, episode in enumerate(episode_ids.tolist()):
        if episode not in cache:
            key = ("noise-level", int(spec.seed), int(episode), int(low), int(high))
            cache[episode] = low + generator_seed(key, ()) % (high - low)
        out[row] = cache[episode]
    return out


def as_keys(episode_ids, steps, batch: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Validated integer key arrays (episode ids, steps) of equal length (`batch` if given)."""
    out = []
    for name, values in (("episode_ids", episode_ids), ("steps", steps)):
        arr = np.asarray(values)
        if arr.ndim == 0:
            raise TadpolError(f"{name} must be a 1-D integer array with one entry per frame, got a scalar")
        if arr.ndim != 1:
            raise TadpolError(f"{name} must be a 1-D integer array, got shape {arr.shape}")
        if arr.size and not np.issubdtype(arr.dtype, np.integer):
            raise TadpolError(f"{name} must be integers (one per frame), got dtype {arr.dtype}")
        out.append(arr if arr.size else arr.astype(np.int64))
    if len(out[0]) != len(out[1]):
        raise TadpolError(f"episode_ids has {len(out[0])} entries but steps has {len(out[1])}")
    if batch is not None and len(out[0]) != batch:
        raise TadpolError(f"got {batch} frames but {len(out[0])} episode ids / steps; give one per frame")
    return out[0], out[1]
