"""A pocket model behind TADPol's reward code: the same TadpolReward, a pixel-space backbone.

    x      = frame uint8 / 255 * 2 - 1, resized to the model resolution; for the 'pair' variant,
             frame t - gap (same episode; clamped to the first frame of the episode's rows in
             the request) stacked before frame t on the channel axis
    x_t    = sqrt(abar_t) x + sqrt(1 - abar_t) eps_0            t = noise_level, eps_0 keyed as in noise.py
    mse    = mean((eps_0 - unet(x_t, t, caption label))^2)
    reward = exp(-kappa * mse), or the contrastive forms with the empty caption (TadpolReward.finish)

Everything after the per-row errors (kappa, contrastive forms, the service's batching) is the
Stable Diffusion path's own code: only how a frame becomes an error differs (no VAE, a caption
label instead of a text embedding).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from tadpol.errors import TadpolError
from tadpol.rewards import hub
from tadpol.rewards.base import Backbone, Request, conditional_and_unconditional, slices
from tadpol.rewards.options import DEFAULT_CONTRASTIVE_SCALE
from tadpol.rewards.pocket.model import model_pixels
from tadpol.rewards.spec import RewardSpec
from tadpol.rewards.tadpol_reward import DenoisingErrors, ErrorRows, TadpolReward


def previous_rows(episode_ids: np.ndarray, steps: np.ndarray, gap: int) -> np.ndarray:
    """For each row, the row holding the same episode's frame `gap` steps earlier; where the request
    does not hold it, the episode's earliest row at or after that step (the first rows of an episode
    fragment pair with its first frame)."""
    prev = np.arange(len(steps))
    for ep in np.unique(episode_ids):
        rows = np.flatnonzero(episode_ids == ep)
        rows = rows[np.argsort(steps[rows], kind="stable")]
        st = steps[rows]
        # position of the first row with step >= s - gap, for each row's step s
        pos = np.searchsorted(st, st - gap, side="left")
        prev[rows] = rows[pos]
    return prev


class PocketBackbone(Backbone):
    """A pocket model folder (tadpol/rewards/pocket/model.py), loaded once."""

    def __init__(self, key, unet, info, alphas_cumprod, device, dtype, max_batch=64):
        super().__init__(key, max_batch)
        self.unet, self.info = unet, info
        self.device, self.dtype = torch.device(device), dtype
        self.alphas = alphas_cumprod.to(self.device)
        self.default_kappa = float(info.default_kappa)
        self.default_contrastive_scale = float(info.default_contrastive_scale or DEFAULT_CONTRASTIVE_SCALE)
        self.native_resolution = int(info.resolution)
        self._labels: dict[str, int] = {}

    @classmethod
    def load(cls, spec: RewardSpec, model: str, max_batch: int = 64) -> PocketBackbone:
        from tadpol.rewards.pocket.model import build_scheduler, load_unet

        device, dtype = spec.resolved_device, hub.torch_dtype(spec.resolved_dtype)
        hub.device_ok(device)
        try:
            unet, info = load_unet(model, device=device, dtype=dtype)
        except (OSError, ValueError) as e:
            if isinstance(e, TadpolError):
                raise
            raise hub.missing("pocket model", model, f"{type(e).__name__}: {str(e).splitlines()[0][:200]}") from None
        return cls(spec.backbone_key, unet, info, build_scheduler().alphas_cumprod.float(), device, dtype, max_batch)

    def make(self, spec: RewardSpec) -> TadpolReward:
        return TadpolReward(spec, self)

    # --- what TadpolReward asks of a backbone ---------------------------------------------------

    def check_resolution(self, resolution: int | None) -> int:
        if resolution not in (None, self.native_resolution):
            raise TadpolError(f"a pocket model scores at its own resolution {self.native_resolution}; "
                              f"leave resolution unset (frames of any size are resized)")
        return self.native_resolution

    def latent_shape(self, resolution: int) -> tuple[int, int, int]:
        return (int(self.unet.config.in_channels), resolution, resolution)

    def embed_prompt(self, prompt: str) -> int:
        """The caption label of a prompt; a prompt that is not a caption or alias is refused."""
        if prompt not in self._labels:
            self._labels[prompt] = self.info.label_of(prompt)
        return self._labels[prompt]

    # --- the batched forward --------------------------------------------------------------------

    def _inputs(self, r: Request, s: slice, prev: np.ndarray | None) -> torch.Tensor:
        x = model_pixels(r.frames[s], self.native_resolution, self.device)
        if prev is not None:
            x = torch.cat([model_pixels(r.frames[prev[s]], self.native_resolution, self.device), x], dim=1)
        return x.to(self.dtype)

    @torch.no_grad()
    def forward(self, requests: Sequence[Request]) -> list[DenoisingErrors]:
        pair = self.info.frames_per_example == 2
        prevs = {id(r): previous_rows(r.episode_ids, r.steps, self.info.frame_gap) if pair else None
                 for r in requests}
        n = sum(r.size for r in requests)
        errors = ErrorRows(n)
        null = self.info.null_label
        for a, b in self.chunks(n):
            parts = list(slices(requests, a, b))
            x = torch.cat([self._inputs(r, s, prevs[id(r)]) for r, s in parts])
            t = torch.cat([r.model.noise_levels_for(r.episode_ids[s]) for r, s in parts]).to(self.device)
            eps = torch.cat([r.model.noise_for(r.episode_ids[s], r.steps[s]) for r, s in parts]).to(
                self.device, self.dtype)
            labels = torch.cat([torch.full((s.stop - s.start,), r.model.prompt_embedding, dtype=torch.long)
                                for r, s in parts]).to(self.device)
            contrastive = torch.cat([torch.full((s.stop - s.start,), r.model.spec.contrastive) for r, s in parts])
            abar = self.alphas[t].view(-1, 1, 1, 1).to(self.dtype)
            noisy = abar.sqrt() * x + (1 - abar).sqrt() * eps
            c_rows = torch.nonzero(contrastive).flatten().to(self.device)
            null_labels = torch.full((len(c_rows),), null, device=self.device)
            pred_c, pred_u = conditional_and_unconditional(self.denoise, self.max_batch, noisy, t, labels,
                                                           c_rows, null_labels)
            errors.record(a, b, eps.float(), pred_c, pred_u, c_rows)
        return errors.split(requests)

    def denoise(self, noisy: torch.Tensor, t: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """The UNet's noise prediction for caption labels (the null label: unconditional)."""
        return self.unet(noisy, t, class_labels=labels).sample
