"""The stub reward: a cheap deterministic function of the pixels and the prompt, no model at all.

    features = 8x8 block means of the frame's RGB, in [-1, 1]   (192 numbers, any frame size)
    r        = sigmoid(w . features / sqrt(192))  with w ~ N(0, 1) seeded by SHA-256(prompt)

Two prompts give two different projections, hence two reward streams; the same prompt gives the
same numbers everywhere. It knows nothing about what the prompt means (see profiles.stand_in_note).
It is what plumbing tests and the local two-core mode use where a real model would be too slow.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import numpy as np

from tadpol.rewards.base import Backbone, Request, RewardModel
from tadpol.rewards.spec import RewardSpec

GRID = 8  # block-mean grid side: 8 x 8 x 3 = 192 features


def block_means(frames: np.ndarray, grid: int = GRID) -> np.ndarray:
    """uint8 [B, H, W, 3] -> float32 [B, grid*grid*3] block means in [-1, 1] (blocks as even as the size allows)."""
    h, w = frames.shape[1:3]
    rows = np.linspace(0, h, grid + 1).astype(int)[:-1]
    cols = np.linspace(0, w, grid + 1).astype(int)[:-1]
    # Sums over uneven blocks with reduceat (frames smaller than the grid repeat edge blocks).
    sums = np.add.reduceat(np.add.reduceat(frames.astype(np.float32), rows, axis=1), cols, axis=2)
    counts = np.diff(np.append(rows, h)).clip(min=1)[:, None] * np.diff(np.append(cols, w)).clip(min=1)[None, :]
    means = sums / counts[None, :, :, None]
    return (means.reshape(len(frames), -1) / 127.5 - 1.0).astype(np.float32)


def prompt_projection(prompt: str, dim: int = GRID * GRID * 3) -> np.ndarray:
    """A fixed N(0, 1) vector from the prompt's SHA-256 (stable across processes)."""
    seed = int.from_bytes(hashlib.sha256(("tadpol-stub|" + prompt).encode()).digest()[:8], "little")
    return np.random.default_rng(seed).standard_normal(dim).astype(np.float32)


def stub_reward(frames: np.ndarray, projection: np.ndarray) -> np.ndarray:
    z = block_means(frames) @ projection / np.sqrt(len(projection))
    return (1.0 / (1.0 + np.exp(-z))).astype(np.float32)


class StubReward(RewardModel):
    def __init__(self, spec: RewardSpec, backbone: StubBackbone):
        super().__init__(spec, backbone)
        self.projection = prompt_projection(spec.prompt)  # the stub's "prompt embedding"

    def finish(self, raw: np.ndarray) -> np.ndarray:
        return raw


class StubBackbone(Backbone):
    def __init__(self, max_batch: int = 4096):
        super().__init__(("stub",), max_batch)

    def make(self, spec: RewardSpec) -> StubReward:
        return StubReward(spec, self)

    def forward(self, requests: Sequence[Request]) -> list[np.ndarray]:
        # Nothing to share between requests: each is one vectorised numpy expression.
        return [stub_reward(r.frames, r.model.projection) for r in requests]
