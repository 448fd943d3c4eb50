"""LIV: the reward is LIV's language-image value, a CLIP RN50 fine-tuned on EpicKitchens.

    V(o) = cos(f_img(o), f_txt(y))            LIV's value (its `sim` with metric 'cos')
    r_t  = V(o_{t+1})                         default (as LIV scores frames, as CLIP-SimPol does)
    r_t  = V(o_{t+1}) - V(o_t)                with option potential=True

The checkpoint. LIV publishes `model.pt` and `config.yaml` (hub `jasonyma/LIV`; LIV's own loader
puts them in ~/.liv/resnet50/). Learned from LIV's public code (penn-pal-lab/LIV, `load_liv` and
`models/model_liv.py`): `torch.load(model.pt)['liv']` is the state dict of
`torch.nn.DataParallel(LIV(...))`, and `LIV.model` is OpenAI CLIP's `CLIP` built by `clip.load("RN50")`,
so every key is 'module.model.' + an OpenAI CLIP key ('visual.layer1.0.conv1.weight',
'visual.attnpool.q_proj.weight', 'transformer.resblocks.0.attn.in_proj_weight', 'text_projection',
...). open_clip's `RN50` (with QuickGELU, as OpenAI's) uses the same names, so the key map strips
the prefix ('module.model.', also accepted: 'model.' or none) and drops OpenAI's non-weight
entries ('input_resolution', 'context_length', 'vocab_size'); BatchNorm counters
('num_batches_tracked', unused at eval) may be absent. Anything else missing, unexpected or of
the wrong shape is refused in one line listing a few keys. The weights are cast to the model dtype
(LIV saves fp16 weights when trained on GPU).

The architecture: open_clip's `RN50` with quick_gelu, unless the folder holds an
`open_clip_config.json` (the tiny test model's small ModifiedResNet).

Preprocessing (LIV's `transforms_tensor`): frames /255, resize the short side to 224 (bilinear,
not antialiased: torchvision's `Resize(antialias=None)`, which on tensors means no antialiasing),
centre crop 224, CLIP's mean/std. Text: CLIP's tokenizer (open_clip ships it).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence

import numpy as np
import torch

from tadpol.errors import MissingModelError, TadpolError
from tadpol.rewards import hub
from tadpol.rewards.base import Request, RewardModel
from tadpol.rewards.clip_reward import ClipBackbone, cosine_reward
from tadpol.rewards.options import LivOptions, parse_options
from tadpol.rewards.spec import RewardSpec

LIV_PREFIX = "module.model."
LIV_CHECKPOINT = "model.pt"
LIV_CONFIG = "config.yaml"
# OpenAI CLIP state dicts may carry these non-parameter entries (open_clip drops them too).
OPENAI_EXTRAS = ("input_resolution", "context_length", "vocab_size")
LIV_ARCH = "RN50"

WHAT = hub.MODEL_KINDS["liv"]  # what messages call the model


def liv_preprocess_cfg(size: int = 224) -> dict:
    from open_clip.constants import OPENAI_DATASET_MEAN, OPENAI_DATASET_STD

    return {"size": size, "mode": "RGB", "mean": list(OPENAI_DATASET_MEAN), "std": list(OPENAI_DATASET_STD),
            "interpolation": "bilinear", "resize_mode": "shortest", "fill_color": 0, "antialias": False}


def potential_difference(values: np.ndarray, episode_ids: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """V(o_{t+1}) - V(o_t) per row, o_t being the row of the same episode at step - 1 (0 where absent)."""
    index = {(int(e), int(s)): i for i, (e, s) in enumerate(zip(episode_ids.tolist(), steps.tolist()))}
    out = np.zeros(len(values), np.float32)
    for i, (e, s) in enumerate(zip(episode_ids.tolist(), steps.tolist())):
        j = index.get((int(e), int(s) - 1))
        if j is not None:
            out[i] = values[i] - values[j]
    return out


def map_liv_keys(checkpoint: dict, expected: dict, source: str) -> dict:
    """LIV's checkpoint -> open_clip state dict (see the module doc); one-line error on a mismatch."""
    state = checkpoint.get("liv", checkpoint) if isinstance(checkpoint, dict) else None
    if not isinstance(state, dict) or not state or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise TadpolError(f"LIV checkpoint {source} holds no state dict (LIV's model.pt keeps it under 'liv')")
    mapped = {}
    for key, value in state.items():
        for prefix in (LIV_PREFIX, "model."):
            if key.startswith(prefix):
                key = key[len(prefix):]
                break
        if key not in OPENAI_EXTRAS:
            mapped[key] = value
    missing = [k for k in expected if k not in mapped and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in mapped if k not in expected]
    wrong = [f"{k} {tuple(mapped[k].shape)} vs {tuple(expected[k].shape)}" for k in expected
             if k in mapped and tuple(mapped[k].shape) != tuple(expected[k].shape)]
    if missing or unexpected or wrong:
        parts = []
        for what, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", wrong)):
            if keys:
                parts.append(f"{len(keys)} {what}: {', '.join(keys[:3])}{', ...' if len(keys) > 3 else ''}")
        raise TadpolError(f"LIV checkpoint {source} does not match the CLIP architecture ({'; '.join(parts)}); "
                          f"expected LIV's model.pt (keys '{LIV_PREFIX}<OpenAI CLIP key>' under 'liv')")
    for k in expected:  # BatchNorm counters the checkpoint left out
        mapped.setdefault(k, expected[k])
    return {k: v.to(expected[k].dtype) for k, v in mapped.items()}


class LivReward(RewardModel):
    def __init__(self, spec: RewardSpec, backbone: LivBackbone):
        super().__init__(spec, backbone)
        self.options: LivOptions = parse_options("liv", spec.options)
        backbone.check_resolution(spec.resolution)
        self.text_embedding = backbone.embed_texts([spec.prompt])[0]  # computed once

    def finish(self, raw) -> np.ndarray:
        image_emb, episode_ids, steps = raw
        values = cosine_reward(image_emb, self.text_embedding)
        if self.options.potential:
            return potential_difference(values, episode_ids, steps)
        return values


class LivBackbone(ClipBackbone):
    """LIV's CLIP (open_clip architecture, LIV's weights) and its preprocessing."""

    @classmethod
    def load(cls, spec: RewardSpec, model: str, max_batch: int = 64) -> LivBackbone:
        import open_clip

        device, dtype = spec.resolved_device, hub.torch_dtype(spec.resolved_dtype)
        hub.device_ok(device)
        folder, checkpoint_path = locate_offline(model)
        arch_cfg, preprocess_cfg = _architecture(folder)
        if arch_cfg is None:  # LIV's RN50: OpenAI's, so QuickGELU
            arch_cfg = dict(open_clip.get_model_config(LIV_ARCH), quick_gelu=True)
        try:
            clip_model = open_clip.CLIP(**arch_cfg)
            tokenizer = open_clip.get_tokenizer(LIV_ARCH)  # CLIP's BPE, context 77
        except (OSError, ValueError, RuntimeError, TypeError) as e:
            raise TadpolError(f"cannot build LIV's CLIP architecture: {type(e).__name__}: "
                              f"{str(e).splitlines()[0][:200]}") from None
        try:
            checkpoint = torch.load(checkpoint_path, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - unpickling raises many types
            raise hub.missing(WHAT, model, f"{LIV_CHECKPOINT} unreadable: {type(e).__name__}") from None
        state = map_liv_keys(checkpoint, clip_model.state_dict(), checkpoint_path)
        clip_model.load_state_dict(state, strict=True)
        clip_model = clip_model.to(device=device, dtype=dtype).eval().requires_grad_(False)
        return cls(spec.backbone_key, clip_model, tokenizer, preprocess_cfg, device, dtype, max_batch)

    def make(self, spec: RewardSpec) -> LivReward:
        return LivReward(spec, self)

    @torch.no_grad()
    def forward(self, requests: Sequence[Request]) -> list:
        # The image embeddings plus each request's keys: the potential form pairs rows by step.
        embeddings = super().forward(requests)
        return [(emb, r.episode_ids, r.steps) for emb, r in zip(embeddings, requests)]


def locate_offline(model: str) -> tuple[str | None, str]:
    """(folder or None, path of model.pt) for a local folder or a hub id in the local cache."""
    if os.path.isdir(model):
        path = os.path.join(model, LIV_CHECKPOINT)
        if not os.path.isfile(path):
            raise hub.missing(WHAT, model, f"no {LIV_CHECKPOINT} in it")
        return model, path
    hub.require_folder(model, WHAT)
    from huggingface_hub import hf_hub_download
    try:
        path = hf_hub_download(model, LIV_CHECKPOINT, local_files_only=True)
    except Exception as e:  # noqa: BLE001 - huggingface_hub raises several unrelated types for "not cached"
        raise hub.missing(WHAT, model, type(e).__name__) from None
    try:
        hf_hub_download(model, LIV_CONFIG, local_files_only=True)
    except Exception:  # noqa: BLE001 - config.yaml is optional here: the architecture is LIV's RN50 either way
        pass
    return os.path.dirname(path), path


def _architecture(folder: str | None) -> tuple[dict | None, dict]:
    """(open_clip model config or None for RN50, preprocess config) of a LIV folder."""
    if folder is not None:
        cfg_path = os.path.join(folder, "open_clip_config.json")
        if os.path.isfile(cfg_path):
            cfg = json.loads(open(cfg_path).read())
            size = cfg["model_cfg"]["vision_cfg"]["image_size"]
            # LIV's transform under what the folder says (a folder written before a key existed
            # still gets LIV's value for it).
            return dict(cfg["model_cfg"]), {**liv_preprocess_cfg(size), **(cfg.get("preprocess_cfg") or {})}
        config = os.path.join(folder, LIV_CONFIG)
        if os.path.isfile(config):
            match = re.search(r"^\s*modelid:\s*['\"]?([\w/-]+)", open(config).read(), re.M)
            if match and match.group(1) != LIV_ARCH:
                raise MissingModelError(
                    f"LIV folder {folder!r} says modelid {match.group(1)!r}; only LIV's RN50 is known "
                    "(or give an open_clip_config.json with the architecture)")
    return None, liv_preprocess_cfg(224)
