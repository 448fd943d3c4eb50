"""The paper's model architectures with random weights: their compute, without their weights.

Used by benchmarks on a GPU (what does scoring with Stable Diffusion 2.1 base cost, batched,
fp16?) where the real checkpoint cannot be downloaded. The folder is written in the same layout
as the real checkpoint and loads through the same code path; its marker says `random`, so every
output made with it carries the stand-in note.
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
