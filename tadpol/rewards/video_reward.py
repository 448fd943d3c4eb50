"""Vid-TADPol: a frozen text-to-video diffusion model scores a trajectory, one dense reward per step.

The paper's formula (section 4.3), with the error taken per frame:

    x_s    = frame_s uint8 / 255 * 2 - 1, resized to the model resolution     (every row s)
    z_s    = vae.encode(x_s).latent_dist.mean * vae.config.scaling_factor      (per frame, 2-D VAE)
    zt_s   = scheduler.add_noise(z_s, eps_s, t)                                (t = noise_level)
    window = the rows of one episode, in step order, cut into windows of clip_length frames
    pred   = unet3d(stack(zt_s for s in window) as [1, C, F, h, w], t, text_embedding(prompt))
    mse_s  = mean over (C, h, w) of (target_s - pred_s)^2                       (per frame)
    reward = exp(-kappa * mse_s), mse_s averaged first over the windows that hold row s

The model is ModelScope's text-to-video (`damo-vilab/text-to-video-ms-1.7b`, from the VideoFusion
authors) in diffusers' layout: unet/ is a `UNet3DConditionModel`, vae/ text_encoder/ tokenizer/
scheduler/ as in Stable Diffusion, so everything but the windowing is TADPol's code
(`StableDiffusionBackbone`: prompt embeddings, preprocessing, epsilon / v targets, contrastive).

Windows (see `window_bounds`). Within each request, rows are grouped by episode id and ordered by
step; each episode's run of n rows is cut into windows [0, L), [S, S + L), ... (L = clip_length,
S = stride, default S = L: non-overlapping). If the last full window does not reach the end, one
more window is aligned to the end, [n - L, n), overlapping its predecessor, so every window the
model sees has its trained length; an episode fragment shorter than L is one shorter window of n
frames. Every row lies in at least one window; a row in several gets the mean of its errors. The
output has one reward per input row, in the input order. A request is scored on its own: an
episode split across two requests is two fragments (relabelling sends whole fragments, TD-MPC
whole episodes; `RewardClient` cuts very large inputs every 4096 rows).

Source noise (per frame, keyed as in noise.py, see `VidTadpolOptions.videofusion_base`):
per-episode = one eps_0 per episode broadcast over time; global = one for the run; per-frame =
fresh every step (the paper's "source noise may vary across timesteps"); or VideoFusion's
decomposition, a shared base (per episode or global) plus a per-frame residual.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from tadpol.errors import TadpolError
from tadpol.rewards import hub
from tadpol.rewards.base import Request, at_fixed_batch, conditional_and_unconditional, slices
from tadpol.rewards.noise import draw, source_noise
from tadpol.rewards.options import VidTadpolOptions, parse_options
from tadpol.rewards.spec import RewardSpec
from tadpol.rewards.tadpol_reward import DenoisingErrors, StableDiffusionBackbone, TadpolReward, _mean_sq

# ModelScope's pipeline generates 16 frames per clip; the UNet itself takes any number.
DEFAULT_CLIP_LENGTH = 16


def window_bounds(n: int, clip_length: int, stride: int) -> list[tuple[int, int]]:
    """[start, stop) windows over n consecutive frames (see the module doc): starts 0, S, 2S, ...
    while a full window fits, plus one end-aligned window if those miss the end; one window of n
    frames when n <= clip_length."""
    if n < 1:
        return []
    if clip_length < 1 or stride < 1 or stride > clip_length:
        raise TadpolError(f"bad window layout: clip_length {clip_length}, stride {stride}")
    if n <= clip_length:
        return [(0, n)]
    bounds = [(s, s + clip_length) for s in range(0, n - clip_length + 1, stride)]
    if bounds[-1][1] < n:
        bounds.append((n - clip_length, n))
    return bounds


def episode_windows(episode_ids: np.ndarray, steps: np.ndarray, clip_length: int, stride: int) -> list[np.ndarray]:
    """Row-index windows of one request: each an int array of rows of one episode in step order."""
    episode_ids, steps = np.asarray(episode_ids), np.asarray(steps)
    windows = []
    _, first = np.unique(episode_ids, return_index=True)
    for ep in episode_ids[np.sort(first)]:  # episodes in order of first appearance
        rows = np.flatnonzero(episode_ids == ep)
        rows = rows[np.argsort(steps[rows], kind="stable")]
        ordered = steps[rows]
        if len(ordered) > 1 and np.any(ordered[1:] == ordered[:-1]):
            dup = ordered[1:][ordered[1:] == ordered[:-1]][0]
            raise TadpolError(f"episode {int(ep)} has step {int(dup)} twice in one request; "
                              "give each (episode, step) once")
        windows += [rows[a:b] for a, b in window_bounds(len(rows), clip_length, stride)]
    return windows


class VidTadpolReward(TadpolReward):
    """TADPol's reward model (prompt embedding, kappa, contrastive forms) with video windows."""

    def __init__(self, spec: RewardSpec, backbone: VideoDiffusionBackbone):
        super().__init__(spec, backbone)
        self.options: VidTadpolOptions = parse_options("vid-tadpol", spec.options)
        self.clip_length = self.options.clip_length or backbone.default_clip_length
        self.stride = self.options.stride or self.clip_length
        if self.stride > self.clip_length:
            raise TadpolError(f"vid-tadpol stride {self.stride} exceeds clip_length {self.clip_length}: "
                              "steps between windows would get no reward")
        if self.options.videofusion_base is not None and spec.schedule == "per-frame":
            raise TadpolError("videofusion_base splits the noise into a shared base and a per-frame residual; "
                              "the base needs schedule per-episode or global, not per-frame")

    def noise_for(self, episode_ids, steps) -> torch.Tensor:
        """eps_0 float32 CPU [B, C, h, w], one per row (frame): exactly what score() adds."""
        base = source_noise(self.spec.seed, self.spec.schedule, episode_ids, steps, self.latent_shape)
        lam = self.options.videofusion_base
        if lam is None:
            return base
        residual = torch.stack([draw(("videofusion-residual", int(self.spec.seed), int(e), int(s)), self.latent_shape)
                                for e, s in zip(np.asarray(episode_ids).tolist(), np.asarray(steps).tolist())])
        return float(np.sqrt(lam)) * base + float(np.sqrt(1.0 - lam)) * residual

    def windows(self, episode_ids, steps) -> list[np.ndarray]:
        """The row windows score() runs the 3-D UNet on (row indices of this request)."""
        return episode_windows(episode_ids, steps, self.clip_length, self.stride)


@dataclass
class _Window:
    request: int         # index into the requests of this pass
    rows: np.ndarray     # global row indices (into the concatenated rows of all requests)


class VideoDiffusionBackbone(StableDiffusionBackbone):
    """The diffusers components of a ModelScope-layout text-to-video checkpoint, loaded once."""

    UNET_CLASS = "UNet3DConditionModel"
    WHAT = hub.MODEL_KINDS["video"]

    @property
    def default_clip_length(self) -> int:
        return int(getattr(self, "marker", {}).get("clip_length", DEFAULT_CLIP_LENGTH))

    def make(self, spec: RewardSpec) -> VidTadpolReward:
        return VidTadpolReward(spec, self)

    def _forward_rows(self, requests: Sequence[Request], resolution: int) -> list[DenoisingErrors]:
        n = sum(r.size for r in requests)
        offsets = np.cumsum([0] + [r.size for r in requests])
        c, h, w = requests[0].model.latent_shape
        noisy = torch.empty((n, c, h, w), dtype=self.dtype, device=self.device)
        target = torch.empty((n, c, h, w), dtype=torch.float32, device=self.device)

        # 1. Per frame: encode, add the keyed noise, and keep what the UNet should predict.
        for a, b in self.chunks(n):
            parts = list(slices(requests, a, b))
            x, t, eps = self.keyed_inputs(parts, resolution)
            latents = at_fixed_batch(self.encode, self.max_batch, x)
            noisy[a:b] = self.scheduler.add_noise(latents, eps, t)
            target[a:b] = self.target(latents, eps, t).float()

        # 2. Windows per episode of each request; equal lengths share one UNet batch.
        by_length: dict[int, list[_Window]] = {}
        for i, r in enumerate(requests):
            for rows in r.model.windows(r.episode_ids, r.steps):
                by_length.setdefault(len(rows), []).append(_Window(i, rows + offsets[i]))

        sum_c = torch.zeros(n, dtype=torch.float64)
        sum_u = torch.zeros(n, dtype=torch.float64)
        sum_cu = torch.zeros(n, dtype=torch.float64)
        count = torch.zeros(n, dtype=torch.float64)
        empty = self.embed_prompt("")
        for length, windows in by_length.items():
            per_call = max(1, self.max_batch // length)  # max_batch counts frames
            for k in range(0, len(windows), per_call):
                batch = windows[k:k + per_call]
                rows = torch.from_numpy(np.stack([wd.rows for wd in batch]))       # [Bw, F]
                models = [requests[wd.request].model for wd in batch]
                sample = noisy[rows.to(self.device)].permute(0, 2, 1, 3, 4)        # [Bw, C, F, h, w]
                # One level per window: a window holds one episode's frames, and t is per episode.
                first_episode = [requests[wd.request].episode_ids[wd.rows[:1] - offsets[wd.request]] for wd in batch]
                t = torch.cat([m.noise_levels_for(ids) for m, ids in zip(models, first_episode)]).to(self.device)
                cond = torch.stack([m.prompt_embedding for m in models])
                c_idx = torch.tensor([j for j, m in enumerate(models) if m.spec.contrastive], dtype=torch.long)
                kc = len(c_idx)
                # Calls at the fixed shape of per_call windows.
                uncond = empty.unsqueeze(0).expand(kc, -1, -1)
                pred_c, pred_u = conditional_and_unconditional(self.denoise, per_call, sample, t, cond,
                                                               c_idx.to(self.device), uncond)
                pred_c = pred_c.permute(0, 2, 1, 3, 4)                             # [Bw, F, C, h, w]
                pred_u = pred_u.permute(0, 2, 1, 3, 4)
                tgt = target[rows.to(self.device)]                                  # [Bw, F, C, h, w]
                flat = rows.flatten()
                sum_c.index_add_(0, flat, _frame_mse(tgt - pred_c).cpu().double().flatten())
                count.index_add_(0, flat, torch.ones(flat.numel(), dtype=torch.float64))
                if kc:
                    c_rows = rows[c_idx].flatten()
                    sum_u.index_add_(0, c_rows,
                                     _frame_mse(tgt[c_idx.to(self.device)] - pred_u).cpu().double().flatten())
                    sum_cu.index_add_(0, c_rows,
                                      _frame_mse(pred_c[c_idx.to(self.device)] - pred_u).cpu().double().flatten())

        assert bool((count > 0).all()), "a row fell outside every window"
        mse_c = (sum_c / count).float().numpy()
        out = []
        for i, r in enumerate(requests):
            sl = slice(int(offsets[i]), int(offsets[i + 1]))
            if r.model.spec.contrastive:
                mse_u = (sum_u[sl] / count[sl]).float().numpy()
                mse_cu = (sum_cu[sl] / count[sl]).float().numpy()
            else:
                mse_u = mse_cu = np.full(r.size, np.nan, np.float32)
            out.append(DenoisingErrors(mse_c[sl], mse_u, mse_cu))
        return out


def _frame_mse(d: torch.Tensor) -> torch.Tensor:
    """[Bw, F, C, h, w] -> [Bw, F]: the mean square per frame (the paper's per-timestep error)."""
    return _mean_sq(d.flatten(0, 1)).view(d.shape[0], d.shape[1])
