"""The paper's model architectures with random weights: their compute, without their weights.

Used by benchmarks on a GPU (what does scoring with Stable Diffusion 2.1 base cost, batched,
fp16?) where the real checkpoint cannot be downloaded. The folder is written in the same layout
as the real checkpoint and loads through the same code path; its marker says `random`, so every
output made with it carries the stand-in note.

The one place for the paper's architectures: `build_paper_modules(family)` builds the modules a
family's reward service loads (on the meta device by default: shapes without memory), which the
cost plan (study/model_cost.py) counts FLOPs, parameters and activations on.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from tadpol.rewards.tiny import MARKER, SD_SCHEDULER, _seeded, clip_tokenizer

# stabilityai/stable-diffusion-2-1-base, unet/config.json (the values that shape compute).
SD21_BASE_UNET = dict(
    sample_size=64, in_channels=4, out_channels=4, layers_per_block=2, norm_num_groups=32,
    block_out_channels=(320, 640, 1280, 1280), attention_head_dim=(5, 10, 20, 20),
    cross_attention_dim=1024, use_linear_projection=True, flip_sin_to_cos=True, freq_shift=0,
    down_block_types=("CrossAttnDownBlock2D",) * 3 + ("DownBlock2D",),
    up_block_types=("UpBlock2D",) + ("CrossAttnUpBlock2D",) * 3,
)
SD21_BASE_VAE = dict(
    in_channels=3, out_channels=3, latent_channels=4, sample_size=512, layers_per_block=2,
    norm_num_groups=32, block_out_channels=(128, 256, 512, 512),
    down_block_types=("DownEncoderBlock2D",) * 4, up_block_types=("UpDecoderBlock2D",) * 4,
    scaling_factor=0.18215,
)
# OpenCLIP ViT-H/14's text tower, as SD 2.x's text_encoder/config.json describes it.
SD21_TEXT = dict(hidden_size=1024, intermediate_size=4096, num_hidden_layers=23,
                 num_attention_heads=16, max_position_embeddings=77, projection_dim=512,
                 hidden_act="gelu")
# Its vocab_size: CLIP's BPE vocabulary (text_encoder/config.json; the tokenizer's length).
CLIP_VOCAB_SIZE = 49408

# damo-vilab/text-to-video-ms-1.7b, unet/config.json (a diffusers UNet3DConditionModel; as in
# diffusers, its attention_head_dim of 64 is read as the number of heads). Its vae/ and
# text_encoder/ have Stable Diffusion 2.x's configs (SD21_BASE_VAE, SD21_TEXT).
T2V_MS_UNET3D = dict(
    sample_size=32, in_channels=4, out_channels=4, layers_per_block=2, norm_num_groups=32,
    block_out_channels=(320, 640, 1280, 1280), attention_head_dim=64, cross_attention_dim=1024,
    down_block_types=("CrossAttnDownBlock3D",) * 3 + ("DownBlock3D",),
    up_block_types=("UpBlock3D",) + ("CrossAttnUpBlock3D",) * 3,
)

# CLIP-SimPol's CLIP (tadpol.rewards.profiles.PAPER_MODELS['clip'], in either of its spellings):
# open_clip's own config of this name (open_clip.get_model_config) is the architecture.
CLIP_SIMPOL_ARCH = "ViT-bigG-14"

# family -> what its paper model is, in words.
PAPER_ARCHITECTURES = {
    "tadpol": "Stable Diffusion 2.1 base",
    "clip": f"OpenCLIP {CLIP_SIMPOL_ARCH}",
    "vid-tadpol": "ModelScope text-to-video 1.7B",
    "liv": "LIV (CLIP RN50)",
}


def build_paper_modules(family: str, device: str = "meta", dtype=None) -> dict:
    """{part: module} of the paper model a family's reward service loads, random weights, eval
    mode, no gradients: 'text_encoder', 'vae', 'unet' for the diffusion families (the video
    model's unet a UNet3DConditionModel), 'clip' (an open_clip CLIP: image and text towers) for
    clip and liv, in `dtype` (a torch dtype; None: the default, float32). On the meta device (the
    default) nothing is allocated."""
    import torch

    from tadpol.errors import choices_error

    if family not in PAPER_ARCHITECTURES:
        raise choices_error("reward family with a paper architecture", family, PAPER_ARCHITECTURES)
    # Built in `dtype` (as the default dtype) rather than cast afterwards: diffusers warns about
    # every cast of a model by `.to(dtype)`.
    default_dtype = torch.get_default_dtype()
    torch.set_default_dtype(dtype or default_dtype)
    try:
        return _build(family, device)
    finally:
        torch.set_default_dtype(default_dtype)


def _build(family: str, device: str) -> dict:
    import torch

    with torch.device(device):
        if family in ("tadpol", "vid-tadpol"):
            import diffusers
            from diffusers import AutoencoderKL
            from transformers import CLIPTextConfig, CLIPTextModel

            unet_class, unet_cfg = (diffusers.UNet2DConditionModel, SD21_BASE_UNET) if family == "tadpol" \
                else (diffusers.UNet3DConditionModel, T2V_MS_UNET3D)
            modules = {"text_encoder": CLIPTextModel(CLIPTextConfig(vocab_size=CLIP_VOCAB_SIZE, **SD21_TEXT)),
                       "vae": AutoencoderKL(**SD21_BASE_VAE), "unet": unet_class(**unet_cfg)}
        else:
            import open_clip

            if family == "clip":
                modules = {"clip": open_clip.CLIP(**open_clip.get_model_config(CLIP_SIMPOL_ARCH))}
            else:
                from tadpol.rewards.liv_reward import LIV_ARCH

                # As LivBackbone.load builds it: OpenAI's RN50, hence QuickGELU.
                modules = {"clip": open_clip.CLIP(**open_clip.get_model_config(LIV_ARCH), quick_gelu=True)}
    for module in modules.values():
        module.eval().requires_grad_(False)
    return modules


def write_sd21_base_random(out: str | os.PathLike, seed: int = 0, dtype: str = "float16") -> Path:
    """Write the SD 2.1 base architecture with random weights (about 2.6 GB in fp16)."""
    import torch
    from diffusers import AutoencoderKL, DDIMScheduler, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel

    out = Path(out)
    if (out / MARKER).exists():
        return out
    torch_dtype = getattr(torch, dtype)
    tokenizer = clip_tokenizer(None)
    text_cfg = CLIPTextConfig(vocab_size=len(tokenizer), bos_token_id=tokenizer.bos_token_id,
                              eos_token_id=tokenizer.eos_token_id,
                              pad_token_id=tokenizer.pad_token_id, **SD21_TEXT)
    parts = {
        "text_encoder": _seeded(seed, lambda: CLIPTextModel(text_cfg)),
        "vae": _seeded(seed + 1, lambda: AutoencoderKL(**SD21_BASE_VAE)),
        "unet": _seeded(seed + 2, lambda: UNet2DConditionModel(**SD21_BASE_UNET)),
    }
    DDIMScheduler(**SD_SCHEDULER).save_pretrained(out / "scheduler")
    tokenizer.save_pretrained(out / "tokenizer")
    for name, module in parts.items():
        module.to(torch_dtype).save_pretrained(out / name)
    (out / MARKER).write_text(json.dumps({
        "name": "sd21-base-random", "kind": "random", "seed": seed,
        "unet_params": sum(p.numel() for p in parts["unet"].parameters()),
    }, indent=2))
    return out
