"""The paper-architecture configs used by GPU benchmarks match the published model sizes."""

import torch
from diffusers import AutoencoderKL, UNet2DConditionModel

from tadpol.rewards.architectures import SD21_BASE_UNET, SD21_BASE_VAE


def _params(module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_sd21_base_unet_has_the_published_size():
    # Built on the meta device: shapes only, no memory. SD 2.x's UNet has 865.9M parameters.
    with torch.device("meta"):
        unet = UNet2DConditionModel(**SD21_BASE_UNET)
        vae = AutoencoderKL(**SD21_BASE_VAE)
    assert abs(_params(unet) - 865_910_724) < 1_000_000
    assert abs(_params(vae) - 83_653_863) < 1_000_000
