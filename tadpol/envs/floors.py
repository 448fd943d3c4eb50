"""Floor appearance: the stock texture, or a procedural green grass (the paper's Dog terrain).

The paper repainted the Dog's terrain as green grass "to better align the environment with the
priors of large models pretrained on internet-scale data". No asset can be downloaded here, so
the grass is synthesised: a green base modulated by multi-octave value noise (patches of light and
shade) and thin blade strokes. Only the floor's texture and material change; the agent's bodies,
geoms and dynamics are never touched.
"""

from __future__ import annotations

import mujoco
import numpy as np

from tadpol.errors import choices_error

FLOORS = ("stock", "grass")

# Base colour and the spread around it, in linear 0..255 RGB. Chosen to look like a lawn under
# the scenes' white head light: clearly green, never saturated to pure (0, 255, 0).
_GRASS_BASE = np.array([68.0, 128.0, 42.0])
_GRASS_LIGHT = np.array([112.0, 170.0, 70.0])
_GRASS_DARK = np.array([36.0, 82.0, 24.0])


def _value_noise(size: int, cells: int, rng: np.random.Generator) -> np.ndarray:
    """Smooth noise in [0, 1]: random values on a `cells` x `cells` lattice, bicubically eased.

    The lattice wraps, so the texture tiles without seams when the floor repeats it.
    """
    lattice = rng.random((cells, cells))
    coords = np.arange(size) * cells / size
    i0 = np.floor(coords).astype(int)
    frac = coords - i0
    ease = frac * frac * (3.0 - 2.0 * frac)
    i1 = (i0 + 1) % cells
    top = lattice[i0][:, i0] * (1 - ease)[None, :] + lattice[i0][:, i1] * ease[None, :]
    bottom = lattice[i1][:, i0] * (1 - ease)[None, :] + lattice[i1][:, i1] * ease[None, :]
    return top * (1 - ease)[:, None] + bottom * ease[:, None]


def grass_texture(size: int = 256, seed: int = 0) -> np.ndarray:
    """A tileable `size` x `size` x 3 uint8 grass texture, identical for the same seed."""
    rng = np.random.default_rng(seed)
    patches = sum(
        _value_noise(size, cells, rng) * weight for cells, weight in ((4, 0.5), (16, 0.3), (64, 0.2))
    )
    shade = np.clip((patches - patches.min()) / (np.ptp(patches) + 1e-9), 0, 1)[..., None]
    image = _GRASS_DARK + (_GRASS_LIGHT - _GRASS_DARK) * shade
    # Blades: short strokes, each a few pixels long and brighter or darker than the ground.
    n_blades = size * size // 24
    ys = rng.integers(0, size, n_blades)
    xs = rng.integers(0, size, n_blades)
    tint = rng.uniform(-28, 28, (n_blades, 1)) + rng.normal(0, 6, (n_blades, 3))
    for dy in range(3):
        image[(ys + dy) % size, xs] += tint * (1.0 - dy / 4.0)
    image = 0.85 * image + 0.15 * _GRASS_BASE
    return np.clip(image, 0, 255).astype(np.uint8)


def _floor_geom(model: mujoco.MjModel) -> int:
    """The floor is the geom named 'floor' or, failing that, the first plane."""
    named = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    if named >= 0:
        return named
    planes = np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)
    if planes.size == 0:
        raise ValueError("this scene has no floor plane to repaint")
    return int(planes[0])


def apply_floor(model: mujoco.MjModel, floor: str, seed: int = 0) -> None:
    """Repaint the floor of `model` in place (before any renderer uploads its textures)."""
    if floor not in FLOORS:
        raise choices_error("floor", floor, FLOORS)
    if floor == "stock":
        return
    geom = _floor_geom(model)
    mat = int(model.geom_matid[geom])
    texid = int(model.mat_texid[mat, mujoco.mjtTextureRole.mjTEXROLE_RGB]) if mat >= 0 else -1
    if texid < 0:
        # An untextured floor (InvertedDoublePendulum's) gets the grass's mean colour.
        model.geom_rgba[geom] = (*(grass_texture(64, seed).reshape(-1, 3).mean(0) / 255.0), 1.0)
        return
    # The geom's own rgba tints the texture when it is set explicitly (Gymnasium's floors set it).
    model.geom_rgba[geom] = (1.0, 1.0, 1.0, 1.0)
    width, height = int(model.tex_width[texid]), int(model.tex_height[texid])
    channels = int(model.tex_nchannel[texid])
    # Write grass at the texture's own resolution, so the buffer layout is unchanged.
    side = max(width, height)
    grass = grass_texture(side, seed)[:height, :width]
    if channels == 4:
        grass = np.concatenate([grass, np.full((height, width, 1), 255, np.uint8)], axis=-1)
    start = int(model.tex_adr[texid])
    model.tex_data[start : start + width * height * channels] = grass.reshape(-1)
    # A white, matte material shows the texture's own colour; grass does not mirror the agent.
    model.mat_rgba[mat] = (1.0, 1.0, 1.0, 1.0)
    model.mat_reflectance[mat] = 0.0
    model.mat_texuniform[mat] = 1
    # About one texture tile per metre keeps the patches readable at every camera distance.
    model.mat_texrepeat[mat] = (1.0, 1.0)
