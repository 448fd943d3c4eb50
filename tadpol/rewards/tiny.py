"""Tiny models of the real architectures, built offline from small configs with random weights.

They exercise the exact loading and scoring code of the real checkpoints (saved with
save_pretrained into the same folder layouts, loaded back by path) at a size two CPU cores score
hundreds of frames a second with. Their rewards mean nothing about the prompt: every output made
with them says so (see profiles.stand_in_note); the marker file written into each folder is how.

Same seed -> identical weights (each model is built under its own forked, seeded torch RNG).
"""

from __future__ import annotations

import gzip
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # annotations only; torch is imported where it is used (tadpol.cli says why)
    import torch


# Written into every tiny model folder; profiles.model_kind looks for it.
MARKER = "tadpol_tiny.json"

# Merges kept from CLIP's BPE for the tiny text encoder (the full table has 48,894): enough to
# tokenize common words as words; anything else falls back to shorter pieces, down to bytes.
TINY_MERGES = 2000

# Stable Diffusion's scheduler: DDIM coefficients over scaled-linear betas (0.00085..0.012).
SD_SCHEDULER = dict(num_train_timesteps=1000, beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear",
                    clip_sample=False, set_alpha_to_one=False, steps_offset=1)


def _bytes_to_unicode() -> dict[int, str]:
    """CLIP/GPT-2 byte-level BPE alphabet: every byte gets a printable unicode character."""
    printable = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1)) \
        + list(range(ord("®"), ord("ÿ") + 1))
    chars = printable[:]
    extra = 0
    for b in range(256):
        if b not in printable:
            printable.append(b)
            chars.append(256 + extra)
            extra += 1
    return dict(zip(printable, map(chr, chars)))


def clip_bpe_tables(n_merges: int | None = None) -> tuple[dict[str, int], list[str]]:
    """(vocab, merges) of the CLIP tokenizer, read from the BPE file open_clip ships (no download)."""
    import open_clip

    path = Path(open_clip.__file__).parent / "bpe_simple_vocab_16e6.txt.gz"
    lines = gzip.open(path).read().decode("utf-8").split("\n")
    merges = lines[1: 49152 - 256 - 2 + 1]  # the first line is a header; CLIP uses 48,894 merges
    if n_merges is not None:
        merges = merges[:n_merges]
    alphabet = list(_bytes_to_unicode().values())
    tokens = alphabet + [c + "</w>" for c in alphabet] + ["".join(m.split()) for m in merges]
    tokens += ["<|startoftext|>", "<|endoftext|>"]
    return {tok: i for i, tok in enumerate(tokens)}, merges


def clip_tokenizer(n_merges: int | None = None):
    """A transformers CLIPTokenizer built offline (n_merges=None: the full CLIP vocabulary)."""
    from transformers import CLIPTokenizer

    vocab, merges = clip_bpe_tables(n_merges)
    tok = CLIPTokenizer(vocab=vocab, merges=[tuple(m.split()) for m in merges])
    tok.model_max_length = 77
    return tok


def _seeded(seed: int, build: Callable[[], object]):
    import torch

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build()


def _tiny_text_encoder(tokenizer, seed: int):
    """A 2-layer CLIP text encoder (hidden 32) over the tiny tokenizer's vocabulary."""
    from transformers import CLIPTextConfig, CLIPTextModel

    text_cfg = CLIPTextConfig(vocab_size=len(tokenizer), hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                              num_attention_heads=4, max_position_embeddings=77, projection_dim=32,
                              bos_token_id=tokenizer.bos_token_id, eos_token_id=tokenizer.eos_token_id,
                              pad_token_id=tokenizer.pad_token_id)
    return _seeded(seed, lambda: CLIPTextModel(text_cfg))


def _tiny_vae(seed: int):
    """Three encoder blocks: 4x downsampling, so 32x32 frames give 8x8x4 latents."""
    from diffusers import AutoencoderKL

    return _seeded(seed, lambda: AutoencoderKL(
        in_channels=3, out_channels=3, latent_channels=4, sample_size=32, layers_per_block=1, norm_num_groups=8,
        down_block_types=("DownEncoderBlock2D",) * 3, up_block_types=("UpDecoderBlock2D",) * 3,
        block_out_channels=(16, 32, 64)))


def _tiny_unet_config(dims: str) -> dict:
    """The tiny UNet of both folders (8x8 latents, two levels, cross-attention on the outer one):
    `dims` "2D" for Stable Diffusion's UNet2DConditionModel, "3D" for ModelScope's UNet3DConditionModel."""
    return dict(sample_size=8, in_channels=4, out_channels=4, layers_per_block=1, norm_num_groups=8,
                block_out_channels=(32, 64), down_block_types=(f"CrossAttnDownBlock{dims}", f"DownBlock{dims}"),
                up_block_types=(f"UpBlock{dims}", f"CrossAttnUpBlock{dims}"), cross_attention_dim=32,
                attention_head_dim=4)


def write_tiny_sd(out: str | os.PathLike, seed: int = 0, prediction_type: str = "epsilon") -> Path:
    """A Stable Diffusion folder (vae/ unet/ scheduler/ tokenizer/ text_encoder/) at 32x32 pixels."""
    from diffusers import DDIMScheduler, UNet2DConditionModel

    out = Path(out)
    tokenizer = clip_tokenizer(TINY_MERGES)
    text_encoder = _tiny_text_encoder(tokenizer, seed)
    vae = _tiny_vae(seed + 1)
    unet = _seeded(seed + 2, lambda: UNet2DConditionModel(**_tiny_unet_config("2D")))
    scheduler = DDIMScheduler(**SD_SCHEDULER, prediction_type=prediction_type)

    scheduler.save_pretrained(out / "scheduler")
    tokenizer.save_pretrained(out / "tokenizer")
    text_encoder.save_pretrained(out / "text_encoder")
    vae.save_pretrained(out / "vae")
    unet.save_pretrained(out / "unet")
    _write_marker(out, "tiny-sd", seed, {"unet_params": _count(unet), "vae_params": _count(vae),
                                         "text_encoder_params": _count(text_encoder),
                                         "prediction_type": prediction_type,
                                         # A random UNet's error is ~1 per element (it predicts ~nothing), so the
                                         # same 1/mse rule as DEFAULT_KAPPA gives 1 here, not 10.
                                         "default_kappa": 1.0})
    return out


# Frames per window of the tiny video model (ModelScope generates 16).
TINY_VIDEO_CLIP_LENGTH = 4


def write_tiny_video(out: str | os.PathLike, seed: int = 0) -> Path:
    """A ModelScope-layout text-to-video folder (vae/ unet/ scheduler/ tokenizer/ text_encoder/) at 32x32.

    The UNet is diffusers' UNet3DConditionModel (what damo-vilab/text-to-video-ms-1.7b ships), the
    VAE, text encoder, tokenizer and scheduler are the tiny Stable Diffusion's.
    """
    from diffusers import DDIMScheduler, UNet3DConditionModel

    out = Path(out)
    tokenizer = clip_tokenizer(TINY_MERGES)
    text_encoder = _tiny_text_encoder(tokenizer, seed)
    vae = _tiny_vae(seed + 1)
    unet = _seeded(seed + 2, lambda: UNet3DConditionModel(**_tiny_unet_config("3D")))
    DDIMScheduler(**SD_SCHEDULER).save_pretrained(out / "scheduler")
    tokenizer.save_pretrained(out / "tokenizer")
    text_encoder.save_pretrained(out / "text_encoder")
    vae.save_pretrained(out / "vae")
    unet.save_pretrained(out / "unet")
    _write_marker(out, "tiny-video", seed, {"unet_params": _count(unet), "vae_params": _count(vae),
                                            "clip_length": TINY_VIDEO_CLIP_LENGTH, "default_kappa": 1.0})
    return out


# A ViT-style open_clip config: 32x32 images, 4x4 patches of 8 pixels, 2 layers per tower. The text
# tower keeps CLIP's 49,408-token vocabulary because open_clip's own (offline) tokenizer emits it.
TINY_CLIP_CONFIG = {
    "embed_dim": 32,
    "vision_cfg": {"image_size": 32, "layers": 2, "width": 32, "head_width": 16, "patch_size": 8},
    "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 32, "heads": 4, "layers": 2},
}


def write_tiny_clip(out: str | os.PathLike, seed: int = 0) -> Path:
    """An open_clip folder (open_clip_config.json + open_clip_model.safetensors), loadable by path."""
    import open_clip
    from open_clip.constants import OPENAI_DATASET_MEAN, OPENAI_DATASET_STD
    from safetensors.torch import save_file

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model = _seeded(seed, lambda: open_clip.CLIP(**TINY_CLIP_CONFIG))
    preprocess = {"size": 32, "mode": "RGB", "mean": list(OPENAI_DATASET_MEAN), "std": list(OPENAI_DATASET_STD),
                  "interpolation": "bicubic", "resize_mode": "shortest", "fill_color": 0}
    (out / "open_clip_config.json").write_text(json.dumps({"model_cfg": TINY_CLIP_CONFIG,
                                                           "preprocess_cfg": preprocess}, indent=2))
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(out / "open_clip_model.safetensors"))
    _write_marker(out, "tiny-clip", seed, {"params": _count(model)})
    return out


# LIV's architecture (OpenAI CLIP with a ModifiedResNet image tower, QuickGELU) at toy size: a
# 4-stage ResNet of width 8 with one bottleneck per stage, 64x64 images (a 2x2 attention pool).
TINY_LIV_CONFIG = {
    "embed_dim": 32,
    "quick_gelu": True,
    "vision_cfg": {"image_size": 64, "layers": [1, 1, 1, 1], "width": 8},
    "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 32, "heads": 4, "layers": 2},
}


def write_tiny_liv(out: str | os.PathLike, seed: int = 0) -> Path:
    """A LIV folder: `model.pt` in LIV's layout ({'liv': state dict of DataParallel(LIV)}, keys
    'module.model.<OpenAI CLIP key>'), LIV's `config.yaml`, and `open_clip_config.json` naming the
    (tiny) architecture -- the real checkpoint has none and is LIV's RN50."""
    import open_clip
    import torch
    from open_clip.constants import OPENAI_DATASET_MEAN, OPENAI_DATASET_STD

    from tadpol.rewards.liv_reward import LIV_PREFIX, liv_preprocess_cfg

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = dict(TINY_LIV_CONFIG)
    model = _seeded(seed, lambda: open_clip.CLIP(**cfg))
    state = {LIV_PREFIX + k: v.contiguous() for k, v in model.state_dict().items()}
    torch.save({"liv": state}, out / "model.pt")
    (out / "config.yaml").write_text("agent:\n  _target_: liv.LIV\n  modelid: tiny-rn\n  metric: cos\n")
    preprocess = liv_preprocess_cfg(TINY_LIV_CONFIG["vision_cfg"]["image_size"])
    assert preprocess["mean"] == list(OPENAI_DATASET_MEAN) and preprocess["std"] == list(OPENAI_DATASET_STD)
    (out / "open_clip_config.json").write_text(json.dumps({"model_cfg": cfg, "preprocess_cfg": preprocess}, indent=2))
    _write_marker(out, "tiny-liv", seed, {"params": _count(model)})
    return out


# Name -> writer.
TINY_WRITERS: dict[str, Callable[..., Path]] = {"tiny-sd": write_tiny_sd, "tiny-clip": write_tiny_clip,
                                                "tiny-video": write_tiny_video, "tiny-liv": write_tiny_liv}

# Which tiny folder each family's 'local' profile uses.
TINY_FOR_FAMILY = {"tadpol": "tiny-sd", "clip": "tiny-clip", "vid-tadpol": "tiny-video", "liv": "tiny-liv"}


def write_tiny_model(name: str, out_dir: str | os.PathLike, seed: int = 0, overwrite: bool = False) -> Path:
    """Write one tiny model to out_dir/name atomically (built in a temp folder, then renamed)."""
    from tadpol.errors import choices_error

    if name not in TINY_WRITERS:
        raise choices_error("tiny model", name, list(TINY_WRITERS))
    out_dir = Path(out_dir).expanduser()
    final = out_dir / name
    if final.exists() and not overwrite:
        return final
    out_dir.mkdir(parents=True, exist_ok=True)
    from tadpol.rewards.hub import quiet_loading
    quiet_loading()  # no "Writing model shards" bars
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=out_dir))
    try:
        TINY_WRITERS[name](tmp / name, seed=seed)
        if overwrite and final.exists():
            shutil.rmtree(final)
        try:
            os.rename(tmp / name, final)
        except OSError:
            # Another process won the race and wrote the same (deterministic) model first.
            if not final.exists():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return final


def write_tiny_models(out_dir: str | os.PathLike, seed: int = 0, overwrite: bool = False) -> dict[str, Path]:
    """Every tiny model under out_dir (tiny-sd, tiny-clip, tiny-video, tiny-liv); what
    `tadpol models tiny --out DIR` runs."""
    return {name: write_tiny_model(name, out_dir, seed, overwrite) for name in TINY_WRITERS}


def read_marker(folder: str | os.PathLike | None) -> dict | None:
    """The tiny-model marker of a model folder or of a hub id's cached snapshot (a stand-in at a
    paper id: tadpol.rewards.stand_ins), or None for other folders and hub ids."""
    if folder is None:
        return None
    path = Path(folder) / MARKER
    if not path.is_file() and not os.path.isdir(folder):
        from tadpol.rewards.hub import cached_file

        cached = cached_file(str(folder), MARKER)
        path = Path(cached) if cached else path
    try:
        return json.loads(path.read_text()) if path.is_file() else None
    except (OSError, ValueError):
        return {"kind": "tiny"}


def _write_marker(out: Path, name: str, seed: int, info: dict) -> None:
    (out / MARKER).write_text(json.dumps({"kind": "tiny", "name": name, "seed": seed, **info}, indent=2))


def _count(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
