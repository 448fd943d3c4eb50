"""CLIP-SimPol: the reward is the cosine similarity of the frame's and the prompt's CLIP embeddings.

    r = <f_img(o_{t+1}) / |f_img|, f_txt(y) / |f_txt|>

with the model's own preprocessing (resize, centre crop, normalise) done on batched tensors.
Optional VLM-RM baseline projection: r = 1 - 0.5 * ||(x - g) P||^2, P = alpha d d^T/|d|^2 + (1-alpha) I,
d = g - b, with x, g, b unit embeddings of image, goal prompt and mean baseline prompt; alpha = 0
is the plain cosine similarity.

Model strings: a local open_clip folder (open_clip_config.json + weights), 'hf-hub:org/repo'
(from the local hub cache), or 'ARCH/TAG' such as 'ViT-bigG-14/laion2b_s39b_b160k' (an open_clip
architecture with a pretrained tag, weights from the local cache).
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from tadpol.errors import TadpolError
from tadpol.rewards import hub
from tadpol.rewards.base import Backbone, Request, RewardModel, at_fixed_batch, slices
from tadpol.rewards.frames import resize, to_unit_tensor
from tadpol.rewards.options import ClipOptions, parse_options
from tadpol.rewards.spec import RewardSpec

WHAT = hub.MODEL_KINDS["clip"]  # what messages call the model


def cosine_reward(image_emb: np.ndarray, text_emb: np.ndarray) -> np.ndarray:
    """Cosine similarity of each image embedding [B, D] with one text embedding [D]."""
    x = image_emb / np.linalg.norm(image_emb, axis=-1, keepdims=True)
    t = text_emb / np.linalg.norm(text_emb)
    return (x @ t).astype(np.float32)


def vlmrm_reward(image_emb: np.ndarray, goal_emb: np.ndarray, baseline_emb: np.ndarray, alpha: float) -> np.ndarray:
    """VLM-RM's goal-baseline projection reward 1 - 0.5 ||(x - g) P||^2 (unit x and g; b a mean of units)."""
    x = image_emb / np.linalg.norm(image_emb, axis=-1, keepdims=True)
    g = goal_emb / np.linalg.norm(goal_emb)
    d = g - baseline_emb
    P = alpha * np.outer(d, d) / float(d @ d) + (1.0 - alpha) * np.eye(len(d))
    return (1.0 - 0.5 * np.sum(((x - g) @ P) ** 2, axis=-1)).astype(np.float32)


def preprocess(images01: torch.Tensor, cfg: dict) -> torch.Tensor:
    """The eval transform of an open_clip preprocess config on float [B, 3, H, W] in [0, 1].

    Same steps as open_clip's PIL pipeline (resize per resize_mode, centre crop, normalise); the
    resize is torch's antialiased interpolation, which matches PIL's to within a few 1/255.
    `antialias: False` in the config resizes without antialiasing (LIV's tensor transform).
    """
    size = cfg["size"]
    size = (size, size) if isinstance(size, int) else tuple(size)
    mode = "bilinear" if cfg.get("interpolation") == "bilinear" else "bicubic"
    resize_mode = cfg.get("resize_mode", "shortest")
    antialias = bool(cfg.get("antialias", True))
    h, w = images01.shape[-2:]
    if resize_mode == "squash":
        x = resize(images01, *size, mode=mode, antialias=antialias)
    elif resize_mode == "shortest":
        if size[0] == size[1]:
            # torchvision Resize(int): the short side becomes `size`, the long side int(size * long / short).
            nh, nw = (size[0], int(size[0] * w / h)) if h <= w else (int(size[1] * h / w), size[1])
        else:  # open_clip's ResizeKeepRatio: scale so the image covers the target
            scale = max(size[0] / h, size[1] / w)
            nh, nw = round(h * scale), round(w * scale)
        x = _center_crop(resize(images01, nh, nw, mode=mode, antialias=antialias), size)
    elif resize_mode == "longest":
        scale = min(size[0] / h, size[1] / w)
        x = resize(images01, max(1, round(h * scale)), max(1, round(w * scale)), mode=mode,
                   antialias=antialias)
        x = _center_pad(x, size, cfg.get("fill_color", 0) / 255.0)
    else:
        raise TadpolError(f"unknown open_clip resize_mode {resize_mode!r}")
    x = x.clamp(0.0, 1.0)  # PIL's bicubic result is clipped to 0..255 before ToTensor
    mean = torch.tensor(cfg["mean"], device=x.device, dtype=x.dtype).view(1, 3, 1, 1)
    std = torch.tensor(cfg["std"], device=x.device, dtype=x.dtype).view(1, 3, 1, 1)
    return (x - mean) / std


def _center_crop(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    h, w = x.shape[-2:]
    top, left = int(round((h - size[0]) / 2.0)), int(round((w - size[1]) / 2.0))
    return x[..., top: top + size[0], left: left + size[1]]


def _center_pad(x: torch.Tensor, size: tuple[int, int], fill: float) -> torch.Tensor:
    h, w = x.shape[-2:]
    top, left = (size[0] - h) // 2, (size[1] - w) // 2
    return F.pad(x, (left, size[1] - w - left, top, size[0] - h - top), value=fill)


class ClipReward(RewardModel):
    def __init__(self, spec: RewardSpec, backbone: ClipBackbone):
        super().__init__(spec, backbone)
        self.options: ClipOptions = parse_options("clip", spec.options)
        backbone.check_resolution(spec.resolution)
        self.text_embedding = backbone.embed_texts([spec.prompt])[0]
        self.baseline_embedding = (backbone.embed_texts(list(self.options.baseline_prompts)).mean(0)
                                   if self.options.baseline_prompts else None)

    def finish(self, image_emb: np.ndarray) -> np.ndarray:
        if self.baseline_embedding is not None:
            return vlmrm_reward(image_emb, self.text_embedding, self.baseline_embedding, self.options.alpha)
        return cosine_reward(image_emb, self.text_embedding)


class ClipBackbone(Backbone):
    def __init__(self, key, model, tokenizer, preprocess_cfg: dict, device, dtype, max_batch=64):
        super().__init__(key, max_batch)
        self.model, self.tokenizer, self.preprocess_cfg = model, tokenizer, dict(preprocess_cfg)
        self.device, self.dtype = torch.device(device), dtype
        size = self.preprocess_cfg["size"]
        self.image_size = (size, size) if isinstance(size, int) else tuple(size)  # (h, w)

    @classmethod
    def load(cls, spec: RewardSpec, model: str, max_batch: int = 64) -> ClipBackbone:
        import open_clip

        device, dtype = spec.resolved_device, hub.torch_dtype(spec.resolved_dtype)
        hub.device_ok(device)
        name, pretrained, quick_gelu = resolve_offline(model)
        try:
            clip_model, _, _ = open_clip.create_model_and_transforms(
                name, pretrained=pretrained, force_quick_gelu=quick_gelu, device="cpu")
            tokenizer = open_clip.get_tokenizer(name)
        except (OSError, ValueError, RuntimeError) as e:
            raise hub.missing(WHAT, model, f"{type(e).__name__}: {str(e).strip().splitlines()[0][:200]}") from None
        cfg = dict(getattr(clip_model.visual, "preprocess_cfg", {}))
        cfg.setdefault("size", clip_model.visual.image_size)
        clip_model = clip_model.to(device=device, dtype=dtype).eval().requires_grad_(False)
        return cls(spec.backbone_key, clip_model, tokenizer, cfg, device, dtype, max_batch)

    def make(self, spec: RewardSpec) -> ClipReward:
        return ClipReward(spec, self)

    def check_resolution(self, resolution: int | None) -> None:
        if resolution is not None and (resolution, resolution) != self.image_size:
            h, w = self.image_size
            raise TadpolError(f"this CLIP model takes {h}x{w} pixel images; leave resolution unset")

    @torch.no_grad()
    def embed_texts(self, texts: list[str]) -> np.ndarray:
        """Unit text embeddings float32 [N, D] (computed at reward-model construction, then kept)."""
        tokens = self.tokenizer(texts).to(self.device)
        emb = self.model.encode_text(tokens, normalize=True)
        return emb.float().cpu().numpy()

    def embed_images(self, x: torch.Tensor) -> torch.Tensor:
        """Unit image embeddings [B, D] of preprocessed images."""
        return self.model.encode_image(x, normalize=True)

    def preprocess(self, frames: np.ndarray) -> torch.Tensor:
        return preprocess(to_unit_tensor(frames, self.device), self.preprocess_cfg).to(self.dtype)

    @torch.no_grad()
    def forward(self, requests: Sequence[Request]) -> list[np.ndarray]:
        # The image tower is the only batched work; each request then scores its own rows against
        # its own text embedding in finish().
        n = sum(r.size for r in requests)
        dim = None
        chunks = []
        for a, b in self.chunks(n):
            x = torch.cat([self.preprocess(r.frames[s]) for r, s in slices(requests, a, b)])
            emb = at_fixed_batch(self.embed_images, self.max_batch, x).float().cpu().numpy()
            chunks.append(emb)
            dim = emb.shape[1]
        all_emb = np.concatenate(chunks) if chunks else np.zeros((0, dim or 1), np.float32)
        out, start = [], 0
        for r in requests:
            out.append(all_emb[start: start + r.size])
            start += r.size
        return out


def resolve_offline(model: str) -> tuple[str, str | None, bool]:
    """(open_clip model name, pretrained file or None, quick_gelu) for a model string, offline."""
    import open_clip

    if os.path.isdir(model):
        if not os.path.isfile(os.path.join(model, "open_clip_config.json")):
            raise hub.missing(WHAT, model, "no open_clip_config.json in it")
        return "local-dir:" + os.path.abspath(model), None, False
    hub.require_folder(model, WHAT)
    if model.startswith(hub.HF_HUB_PREFIX):
        from huggingface_hub import snapshot_download
        try:
            return "local-dir:" + snapshot_download(model[len(hub.HF_HUB_PREFIX):], local_files_only=True), None, False
        except Exception as e:  # noqa: BLE001 - huggingface_hub raises several unrelated types for "not cached"
            raise hub.missing(WHAT, model, type(e).__name__) from None
    arch, _, tag = model.partition("/")
    if arch not in open_clip.list_models():
        raise hub.missing(WHAT, model, "not a local folder, an hf-hub: id, or a known open_clip ARCH/TAG")
    if not tag:
        tags = [t for a, t in open_clip.list_pretrained() if a == arch]
        raise TadpolError(f"CLIP model {model!r} needs a pretrained tag, e.g. {arch}/{tags[0] if tags else 'TAG'}")
    cfg = open_clip.get_pretrained_cfg(arch, tag)
    if not cfg:
        raise TadpolError(f"open_clip has no pretrained tag {tag!r} for {arch}")
    return arch, _cached_weights(model, cfg), bool(cfg.get("quick_gelu", False))


def _cached_weights(model: str, cfg: dict) -> str:
    """The local file of an open_clip pretrained config (hub cache or open_clip's url cache), or MissingModelError."""
    if cfg.get("hf_hub"):
        from huggingface_hub import hf_hub_download
        repo, filename = os.path.split(cfg["hf_hub"])  # 'org/repo/' or 'org/repo/file.bin'
        names = [filename] if filename else ["open_clip_model.safetensors", "open_clip_pytorch_model.bin"]
        for name in names:
            try:
                return hf_hub_download(repo, name, local_files_only=True)
            except Exception:  # noqa: BLE001 - not cached under this name: try the next
                continue
    if cfg.get("url"):
        path = os.path.join(os.path.expanduser("~/.cache/clip"), os.path.basename(cfg["url"]))
        if os.path.isfile(path):
            return path
    raise hub.missing(WHAT, model)
