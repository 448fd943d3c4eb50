"""TADPol: the reward is how well a frozen text-to-image diffusion model denoises the frame.

    x      = frame uint8 / 255 * 2 - 1, resized (bilinear, antialiased) to the model resolution
    z      = vae.encode(x).latent_dist.mean * vae.config.scaling_factor
    z_t    = scheduler.add_noise(z, eps_0, t)          t = noise_level (paper: 450 of 1000), or drawn
                                                        per episode from noise_level_range
    pred   = unet(z_t, t, encoder_hidden_states=text_embedding(prompt)).sample
    target = eps_0, or scheduler.get_velocity(z, eps_0, t) for a v-prediction model
    mse    = mean over latent elements of (target - pred)^2
    reward = exp(-kappa * mse)

The latent mean (not a sample) is used so that the only randomness is the keyed eps_0.

Contrastive (beyond the paper, after the authors' later code): one more UNet row per frame with
the empty prompt, and the reward is how much the prompt lowers the error, d = mse_u - mse_c,
which cancels frames that are merely easy to denoise (see TadpolOptions for the forms).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from tadpol.errors import TadpolError
from tadpol.rewards import hub
from tadpol.rewards.base import Backbone, Request, RewardModel, at_fixed_batch, conditional_and_unconditional, slices
from tadpol.rewards.frames import resize, to_unit_tensor
from tadpol.rewards.noise import noise_levels, source_noise
from tadpol.rewards.options import DEFAULT_CONTRASTIVE_SCALE, DEFAULT_KAPPA, TadpolOptions, parse_options
from tadpol.rewards.spec import RewardSpec
from tadpol.rewards.tiny import read_marker


def kappa_for_typical_mse(typical_mse: float) -> float:
    """The kappa that makes the reward most sensitive at this error level (1 / mse)."""
    if not typical_mse > 0:
        raise TadpolError(f"typical mse must be positive, got {typical_mse}")
    return 1.0 / typical_mse


def reward_from_mse(mse: np.ndarray, kappa: float) -> np.ndarray:
    """The paper's bounded reward exp(-kappa * mse), in (0, 1]."""
    return np.exp(-kappa * np.asarray(mse, dtype=np.float64)).astype(np.float32)


def symlog(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.log1p(np.abs(x))


def contrastive_reward(mse_cond, mse_uncond, mse_cond_uncond, form: str, scale: float) -> np.ndarray:
    """Reward from how much the prompt helps the denoiser (see TadpolOptions.contrastive_form)."""
    d = np.asarray(mse_uncond, np.float64) - np.asarray(mse_cond, np.float64)
    if form == "raw":
        out = d
    elif form == "symlog":
        out = symlog(scale * d)
    elif form == "sigmoid":
        out = 1.0 / (1.0 + np.exp(-scale * d))
    elif form == "authors":
        out = symlog(10.0 * scale * np.asarray(mse_cond_uncond, np.float64)) + symlog(scale * d)
    else:  # TadpolOptions validated it already
        raise TadpolError(f"unknown contrastive form {form!r}")
    return out.astype(np.float32)


@dataclass(frozen=True)
class DenoisingErrors:
    """Per-row errors of one request (NaN where a row needed no unconditional pass)."""

    mse_cond: np.ndarray          # mean((target - pred_cond)^2)
    mse_uncond: np.ndarray        # mean((target - pred_uncond)^2)
    mse_cond_uncond: np.ndarray   # mean((pred_cond - pred_uncond)^2)


class ErrorRows:
    """The per-row errors of n rows scored in chunks, split back into one DenoisingErrors per request."""

    def __init__(self, n: int):
        self.mse_c = torch.empty(n, dtype=torch.float32)
        self.mse_u = torch.full((n,), float("nan"), dtype=torch.float32)
        self.mse_cu = torch.full((n,), float("nan"), dtype=torch.float32)

    def record(self, a: int, b: int, target, pred_c, pred_u, c_rows) -> None:
        """Rows [a, b): target and conditional predictions for all, unconditional ones for c_rows."""
        self.mse_c[a:b] = _mean_sq(target - pred_c).cpu()
        if len(c_rows):
            rows = c_rows.cpu() + a
            self.mse_u[rows] = _mean_sq(target[c_rows] - pred_u).cpu()
            self.mse_cu[rows] = _mean_sq(pred_c[c_rows] - pred_u).cpu()

    def split(self, requests: Sequence[Request]) -> list[DenoisingErrors]:
        out, start = [], 0
        for r in requests:
            sl = slice(start, start + r.size)
            out.append(DenoisingErrors(self.mse_c[sl].numpy(), self.mse_u[sl].numpy(), self.mse_cu[sl].numpy()))
            start += r.size
        return out


class TadpolReward(RewardModel):
    def __init__(self, spec: RewardSpec, backbone: StableDiffusionBackbone):
        super().__init__(spec, backbone)
        self.options: TadpolOptions = parse_options(spec.family, spec.options)  # vid-tadpol: a subclass
        self.kappa = float(spec.kappa) if spec.kappa is not None else backbone.default_kappa
        self.contrastive_scale = (float(self.options.contrastive_scale) if self.options.contrastive_scale is not None
                                  else backbone.default_contrastive_scale)
        self.resolution = backbone.check_resolution(spec.resolution)
        self.latent_shape = backbone.latent_shape(self.resolution)
        # Cached once: the service builds one of these per distinct spec.
        self.prompt_embedding = backbone.embed_prompt(spec.prompt)
        if spec.contrastive:
            backbone.embed_prompt("")  # the unconditional rows' embedding, cached on the backbone

    def noise_for(self, episode_ids, steps) -> torch.Tensor:
        """eps_0 float32 CPU [B, C, h, w] for these keys: exactly what score() adds (cast to the model dtype)."""
        return source_noise(self.spec.seed, self.spec.schedule, episode_ids, steps, self.latent_shape)

    def noise_levels_for(self, episode_ids) -> torch.Tensor:
        """The timestep t of each row (int64 CPU [B]): the spec's noise level, or the level its
        noise_level_range draws for the row's episode (tadpol.rewards.noise.noise_levels)."""
        return torch.from_numpy(noise_levels(self.spec, episode_ids))

    def finish(self, raw: DenoisingErrors) -> np.ndarray:
        if self.spec.contrastive:
            return contrastive_reward(raw.mse_cond, raw.mse_uncond, raw.mse_cond_uncond,
                                      self.options.contrastive_form, self.contrastive_scale)
        return reward_from_mse(raw.mse_cond, self.kappa)

    def errors(self, frames, episode_ids, steps) -> DenoisingErrors:
        """The raw per-frame errors, for calibrating kappa or inspecting the reward landscape."""
        return self.backbone.forward([self.backbone.check(self, frames, episode_ids, steps)])[0]


class StableDiffusionBackbone(Backbone):
    """The diffusers components of a Stable Diffusion checkpoint, loaded once."""

    # What `load` builds the UNet with and calls the model in messages (the video backbone differs).
    UNET_CLASS = "UNet2DConditionModel"
    WHAT = hub.MODEL_KINDS["sd"]

    def __init__(self, key, vae, unet, scheduler, tokenizer, text_encoder, device, dtype, max_batch=32,
                 default_kappa: float = DEFAULT_KAPPA):
        super().__init__(key, max_batch)
        self.default_kappa = default_kappa
        self.default_contrastive_scale = DEFAULT_CONTRASTIVE_SCALE
        self.vae, self.unet, self.scheduler = vae, unet, scheduler
        self.tokenizer, self.text_encoder = tokenizer, text_encoder
        self.device, self.dtype = torch.device(device), dtype
        self.vae_scale = 2 ** (len(vae.config.block_out_channels) - 1)
        # The UNet halves the latent once per down block but the last.
        self.unet_multiple = 2 ** (len(unet.config.block_out_channels) - 1)
        self.native_resolution = int(unet.config.sample_size) * self.vae_scale
        self.prediction_type = scheduler.config.prediction_type
        if self.prediction_type not in ("epsilon", "v_prediction"):
            raise TadpolError(
                f"the scheduler predicts {self.prediction_type!r}; TADPol supports epsilon and v_prediction models")
        self._embeddings: dict[str, torch.Tensor] = {}

    @classmethod
    def load(cls, spec: RewardSpec, model: str, max_batch: int = 32) -> StableDiffusionBackbone:
        import diffusers
        from diffusers import AutoencoderKL, DDIMScheduler
        from transformers import CLIPTextModel, CLIPTokenizer

        unet_class = getattr(diffusers, cls.UNET_CLASS)
        device, dtype = spec.resolved_device, hub.torch_dtype(spec.resolved_dtype)
        hub.device_ok(device)
        hub.require_folder(model, cls.WHAT)
        kw = dict(local_files_only=True)
        mkw = dict(kw, low_cpu_mem_usage=False)  # without `accelerate` diffusers warns unless told
        try:
            # DDIM coefficients from the checkpoint's own scheduler config (the paper: DDIM with
            # SD's scaled-linear betas); only alphas_cumprod is used (add_noise / get_velocity).
            hub.quiet_loading()
            scheduler = DDIMScheduler.from_pretrained(model, subfolder="scheduler", **kw)
            tokenizer = CLIPTokenizer.from_pretrained(model, subfolder="tokenizer", **kw)
            text_encoder = CLIPTextModel.from_pretrained(model, subfolder="text_encoder", dtype=dtype, **kw)
            vae = AutoencoderKL.from_pretrained(model, subfolder="vae", torch_dtype=dtype, **mkw)
            unet = unet_class.from_pretrained(model, subfolder="unet", torch_dtype=dtype, **mkw)
        except (OSError, ValueError) as e:
            raise hub.missing(cls.WHAT, model, _first_line(e)) from None
        for m in (text_encoder, vae, unet):
            m.to(device).eval().requires_grad_(False)
        # A tiny model's folder says which kappa suits it (its errors are ~1, a trained model's ~0.1).
        marker = read_marker(model) or {}
        kappa = marker.get("default_kappa", DEFAULT_KAPPA)
        backbone = cls(spec.backbone_key, vae, unet, scheduler, tokenizer, text_encoder, device, dtype, max_batch,
                       default_kappa=float(kappa))
        backbone.marker = marker
        return backbone

    def make(self, spec: RewardSpec) -> TadpolReward:
        return TadpolReward(spec, self)

    # --- pieces ---------------------------------------------------------------------------------

    def check_resolution(self, resolution: int | None) -> int:
        res = self.native_resolution if resolution is None else resolution
        multiple = self.vae_scale * self.unet_multiple
        if res % multiple:
            raise TadpolError(f"resolution {res} must be a multiple of {multiple} for this model")
        return res

    def latent_shape(self, resolution: int) -> tuple[int, int, int]:
        side = resolution // self.vae_scale
        return (int(self.unet.config.in_channels), side, side)

    @torch.no_grad()
    def embed_prompt(self, prompt: str) -> torch.Tensor:
        """Text encoder's last hidden state [L, D] for the prompt (cached per prompt), as SD pipelines do."""
        if prompt not in self._embeddings:
            tokens = self.tokenizer(prompt, padding="max_length", max_length=self.tokenizer.model_max_length,
                                    truncation=True, return_tensors="pt")
            mask = tokens.attention_mask.to(self.device) \
                if getattr(self.text_encoder.config, "use_attention_mask", False) else None
            hidden = self.text_encoder(tokens.input_ids.to(self.device), attention_mask=mask)[0]
            self._embeddings[prompt] = hidden[0].to(self.dtype)
        return self._embeddings[prompt]

    def preprocess(self, frames: np.ndarray, resolution: int) -> torch.Tensor:
        """uint8 [B, H, W, 3] -> [B, 3, R, R] in [-1, 1] on the device, model dtype."""
        x = to_unit_tensor(frames, self.device).mul_(2.0).sub_(1.0)
        return resize(x, resolution, resolution, mode="bilinear").to(self.dtype)

    def target(self, latents: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """What the UNet predicts: eps_0 for epsilon models, v for v-prediction models."""
        if self.prediction_type == "v_prediction":
            return self.scheduler.get_velocity(latents, noise, t)
        return noise

    # --- the batched forward --------------------------------------------------------------------

    @torch.no_grad()
    def forward(self, requests: Sequence[Request]) -> list[DenoisingErrors]:
        # Rows of different resolutions cannot share a tensor: one concatenated pass per resolution.
        results: list[DenoisingErrors | None] = [None] * len(requests)
        by_res: dict[int, list[int]] = {}
        for i, req in enumerate(requests):
            by_res.setdefault(req.model.resolution, []).append(i)
        for res, idx in by_res.items():
            errs = self._forward_rows([requests[i] for i in idx], res)
            for i, e in zip(idx, errs):
                results[i] = e
        return results

    def _forward_rows(self, requests: Sequence[Request], resolution: int) -> list[DenoisingErrors]:
        n = sum(r.size for r in requests)
        errors = ErrorRows(n)
        empty = self.embed_prompt("")
        for a, b in self.chunks(n):
            # Per-row inputs of the requests overlapping rows [a, b), concatenated; built per chunk
            # so a request of thousands of frames never sits on the device at full resolution.
            parts = list(slices(requests, a, b))
            x, t, eps = self.keyed_inputs(parts, resolution)
            cond = torch.cat([r.model.prompt_embedding.unsqueeze(0).expand(s.stop - s.start, -1, -1) for r, s in parts])
            contrastive = torch.cat([torch.full((s.stop - s.start,), r.model.spec.contrastive) for r, s in parts])

            latents = at_fixed_batch(self.encode, self.max_batch, x)
            noisy = self.scheduler.add_noise(latents, eps, t)
            target = self.target(latents, eps, t).float()
            c_rows = torch.nonzero(contrastive).flatten().to(self.device)
            uncond = empty.unsqueeze(0).expand(len(c_rows), -1, -1)
            pred_c, pred_u = conditional_and_unconditional(self.denoise, self.max_batch, noisy, t, cond,
                                                           c_rows, uncond)
            errors.record(a, b, target, pred_c, pred_u, c_rows)
        return errors.split(requests)

    def keyed_inputs(self, parts, resolution: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The rows of (request, row slice) `parts`, concatenated: frames in [-1, 1] at `resolution`,
        and each row's noise level and source noise, drawn from its request's keys (episode, step)."""
        x = torch.cat([self.preprocess(r.frames[s], resolution) for r, s in parts])
        t = torch.cat([r.model.noise_levels_for(r.episode_ids[s]) for r, s in parts]).to(self.device)
        eps = torch.cat([r.model.noise_for(r.episode_ids[s], r.steps[s]) for r, s in parts]).to(
            self.device, self.dtype)
        return x, t, eps

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Images in [-1, 1] -> scaled latent means (the VAE's mean, times its scaling factor)."""
        return self.vae.encode(x).latent_dist.mean * self.vae.config.scaling_factor

    def denoise(self, noisy: torch.Tensor, t: torch.Tensor, text_embeddings: torch.Tensor) -> torch.Tensor:
        """The UNet's prediction (epsilon or v, as its scheduler is configured)."""
        return self.unet(noisy, t, encoder_hidden_states=text_embeddings).sample


def _mean_sq(d: torch.Tensor) -> torch.Tensor:
    """Mean of squares over all but the batch axis (a mean, not the paper's ||.||^2 sum: see the note)."""
    return d.pow(2).flatten(1).mean(1)


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0][:200]}" if text else type(e).__name__
