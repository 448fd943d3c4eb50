"""What every reward family shares: a Backbone (loaded weights) and RewardModels on top of it.

A Backbone holds weights once. A RewardModel is a spec (prompt, noise level, kappa, ...) bound to a
backbone, with its prompt embeddings computed at construction. `Backbone.score_many` scores the
requests of many reward models in shared forward passes -- what the reward service does with the
requests of concurrent trials -- and `RewardModel.score` is score_many with one request, so there
is one code path. Networks are called at one fixed batch shape (`at_fixed_batch`), so "alone" and
"mixed" give the same numbers bit for bit.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tadpol.errors import TadpolError
from tadpol.rewards.frames import check_frames
from tadpol.rewards.noise import as_keys
from tadpol.rewards.spec import RewardSpec


@dataclass(frozen=True)
class Request:
    """One checked request: frames uint8 [B, H, W, 3] with one episode id and step per frame."""

    model: RewardModel
    frames: np.ndarray
    episode_ids: np.ndarray
    steps: np.ndarray

    @property
    def size(self) -> int:
        return self.frames.shape[0]


class RewardModel(ABC):
    """A reward stream: `score(frames, episode_ids, steps) -> float32 [B]`."""

    def __init__(self, spec: RewardSpec, backbone: Backbone):
        if spec.backbone_key != backbone.key:
            raise TadpolError(
                f"reward spec needs backbone {spec.backbone_key} but was given {backbone.key}")
        self.spec = spec
        self.backbone = backbone

    def score(self, frames, episode_ids, steps) -> np.ndarray:
        """Rewards float32 [B] for uint8 frames [B, H, W, 3] (any size: they are resized)."""
        return self.backbone.score_many([(self, frames, episode_ids, steps)])[0]

    @abstractmethod
    def finish(self, raw: Any) -> np.ndarray:
        """The rewards float32 [B] of one request from the backbone's raw per-row outputs."""

    @property
    def stand_in_note(self) -> str | None:
        """A sentence for every output made with a stub/tiny/untrained model, else None."""
        from tadpol.rewards.profiles import stand_in_note
        return stand_in_note(self.spec)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.spec.family!r}, prompt={self.spec.prompt!r})"


class Backbone(ABC):
    """Loaded weights shared by every RewardModel whose spec has the same `backbone_key`."""

    def __init__(self, key: tuple, max_batch: int):
        if max_batch < 1:
            raise TadpolError(f"max_batch must be at least 1, got {max_batch}")
        self.key = key
        self.max_batch = max_batch
        self._models: dict[RewardSpec, RewardModel] = {}

    @abstractmethod
    def make(self, spec: RewardSpec) -> RewardModel:
        """A reward model for `spec` on these weights (prompt embeddings computed here, once)."""

    def model_for(self, spec: RewardSpec) -> RewardModel:
        """The reward model of `spec` on this backbone, built once and kept (the service's cache)."""
        if spec not in self._models:
            self._models[spec] = self.make(spec)
        return self._models[spec]

    @abstractmethod
    def forward(self, requests: Sequence[Request]) -> list[Any]:
        """Raw per-request outputs, scoring all rows in shared chunks of at most max_batch."""

    def score_many(self, requests: Sequence[tuple]) -> list[np.ndarray]:
        """[(reward_model or spec, frames, episode_ids, steps), ...] -> one float32 [B_i] array per request.

        A RewardSpec in place of a model is looked up with model_for (built on first use), so a
        service can pass the specs its callers sent.
        """
        checked = [self.check(*req) for req in requests]
        if not checked:
            return []
        raw = self.forward(checked)
        out = []
        for req, r in zip(checked, raw):
            rewards = np.asarray(req.model.finish(r), dtype=np.float32)
            assert rewards.shape == (req.size,), (rewards.shape, req.size)
            out.append(rewards)
        return out

    def check(self, model, frames, episode_ids, steps) -> Request:
        if isinstance(model, RewardSpec):
            if model.backbone_key != self.key:
                raise TadpolError(f"reward spec needs backbone {model.backbone_key} but this one holds {self.key}")
            model = self.model_for(model)
        if not isinstance(model, RewardModel) or model.backbone is not self:
            raise TadpolError("every request must carry a reward model built on this backbone")
        frames = check_frames(frames)
        episode_ids, steps = as_keys(episode_ids, steps, batch=frames.shape[0])
        return Request(model, frames, episode_ids, steps)

    def chunks(self, n: int):
        """Row ranges [start, stop) of at most max_batch rows covering 0..n."""
        return [(i, min(i + self.max_batch, n)) for i in range(0, n, self.max_batch)]


def at_fixed_batch(fn, rows: int, *tensors):
    """`fn(*tensors)` with every tensor's first axis padded to exactly `rows` (by repeating its
    last row); the output is cut back to the real rows.

    Why: kernels are chosen by shape, so one frame scored beside different neighbours, or in a
    chunk of another size, differs in the last bits, and an RL run amplifies such bits into a
    different run. At one fixed shape a row's output is a function of that row alone (checked
    bit for bit in tests/test_rewards_tadpol.py), whatever the service batched it with, so a text
    reward run reproduces. The cost: a request smaller than `rows` pays for `rows`.
    """
    import torch

    n = tensors[0].shape[0]
    if not 0 < n <= rows:
        raise ValueError(f"at_fixed_batch takes 1..{rows} rows, got {n}")
    if n < rows:
        tensors = tuple(torch.cat([x, x[-1:].expand(rows - n, *x.shape[1:])]) for x in tensors)
    # Contiguous always: a full chunk must reach the kernels in the same memory layout as a padded one.
    return fn(*(x.contiguous() for x in tensors))[:n]


def conditional_and_unconditional(denoise, rows: int, x, t, cond, c_rows, uncond):
    """`denoise(x, t, cond)` for every row, and `denoise(x[c_rows], t[c_rows], uncond)` for the
    contrastive rows (`uncond`: the empty prompt's conditioning, one per contrastive row): two
    calls at the fixed shape of `rows` (at_fixed_batch), so a row's prediction does not depend on
    which of its neighbours are contrastive. Returns (conditional, unconditional) as float32."""
    pred_c = at_fixed_batch(denoise, rows, x, t, cond).float()
    if not len(c_rows):
        return pred_c, pred_c[:0]
    return pred_c, at_fixed_batch(denoise, rows, x[c_rows], t[c_rows], uncond).float()


def slices(requests: Sequence[Request], a: int, b: int):
    """(request, row slice) pairs covering rows [a, b) of the requests laid end to end."""
    start = 0
    for r in requests:
        lo, hi = max(a, start), min(b, start + r.size)
        if lo < hi:
            yield r, slice(lo - start, hi - start)
        start += r.size
