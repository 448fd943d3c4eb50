"""Checking rendered frames and turning them into model input tensors."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING

import numpy as np

from tadpol.errors import TadpolError

if TYPE_CHECKING:  # annotations only; torch is imported where it is used (tadpol.cli says why)
    import torch


def check_frames(frames) -> np.ndarray:
    """`frames` as a uint8 [B, H, W, 3] array, or a TadpolError saying what is wrong with it."""
    torch = sys.modules.get("torch")  # frames can be a tensor only where torch is imported
    if torch is not None and isinstance(frames, torch.Tensor):
        frames = frames.detach().cpu().numpy()
    if not isinstance(frames, np.ndarray):
        raise TadpolError(f"frames must be a uint8 numpy array [B, H, W, 3], got {type(frames).__name__}")
    if frames.ndim == 3:
        raise TadpolError(
            f"frames have shape {frames.shape}: a grayscale batch [B, H, W] or a single frame; "
            "give RGB frames as uint8 [B, H, W, 3] (add a batch axis for one frame)")
    if frames.ndim != 4:
        raise TadpolError(f"frames must be 4-D uint8 [B, H, W, 3], got {frames.ndim}-D shape {frames.shape}")
    if frames.shape[-1] != 3:
        raise TadpolError(f"frames must have 3 RGB channels last [B, H, W, 3], got shape {frames.shape}")
    if frames.dtype != np.uint8:
        raise TadpolError(
            f"frames must be uint8 (0..255 as rendered), got {frames.dtype}; "
            "convert floats with (x * 255).astype(np.uint8)")
    if frames.shape[0] < 1:
        raise TadpolError("got an empty batch of frames; give at least one frame")
    if frames.shape[1] < 2 or frames.shape[2] < 2:
        raise TadpolError(f"frames of {frames.shape[1]}x{frames.shape[2]} pixels are too small to score")
    return frames


def to_unit_tensor(frames: np.ndarray, device: str | torch.device) -> torch.Tensor:
    """uint8 [B, H, W, 3] -> float32 [B, 3, H, W] in [0, 1] on `device` (converted there: 4x less to copy)."""
    frames = np.ascontiguousarray(frames)
    if not frames.flags.writeable:
        # Frames from Ray's object store arrive as read-only views; torch wraps only writable
        # memory (else a warning of undefined behaviour in every service's log). The uint8 copy
        # is small next to any model.
        frames = frames.copy()
    import torch

    t = torch.from_numpy(frames).to(device)
    return t.permute(0, 3, 1, 2).float().div_(255.0)


def resize(images: torch.Tensor, height: int, width: int, mode: str = "bilinear",
           antialias: bool = True) -> torch.Tensor:
    """Resize float [B, C, H, W] (antialiased when shrinking, unless told not to), a no-op at
    the target size."""
    if images.shape[-2:] == (height, width):
        return images
    import torch.nn.functional as F

    return F.interpolate(images, size=(height, width), mode=mode, antialias=antialias, align_corners=False)
