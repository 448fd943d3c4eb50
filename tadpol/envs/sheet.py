"""Labelled grids of frames: contact sheets of envs, captions under videos."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw, ImageFont


def caption(frame: np.ndarray, text: str, height: int = 18) -> np.ndarray:
    """`frame` with a black strip of white `text` underneath."""
    strip = Image.new("RGB", (frame.shape[1], height), (0, 0, 0))
    ImageDraw.Draw(strip).text((4, 3), text, fill=(255, 255, 255), font=ImageFont.load_default())
    return np.concatenate([frame, np.asarray(strip)], axis=0)


def contact_sheet(frames: dict[str, np.ndarray], columns: int = 4) -> np.ndarray:
    """Frames (all the same size) labelled with their names, `columns` to a row."""
    tiles = [caption(f, name) for name, f in frames.items()]
    blank = np.zeros_like(tiles[0])
    rows = []
    for start in range(0, len(tiles), columns):
        row = tiles[start : start + columns]
        row += [blank] * (columns - len(row)) if len(tiles) > columns else []
        rows.append(np.concatenate(row, axis=1))
    return np.concatenate(rows, axis=0)
