"""One offscreen MuJoCo renderer for every environment, fast on a CPU by default.

Shipped MuJoCo scenes spend most of a software-rendered frame on a 4096^2 shadow map, and most
of the rest on 4x multisample anti-aliasing. Three qualities:

- `fast` (default): no shadows, reflections or multisampling. The agent, the floor and the sky
  are drawn with the same geometry, materials, textures and lights; edges are aliased. (The
  skybox is kept: it costs nothing measurable, and a black sky is further from the photographs
  a text-to-image model was trained on.)
- `smooth`: `fast` with MuJoCo's multisampling kept (anti-aliased edges, ~4x the cost on a CPU).
- `full`: the scene as shipped.

Gymnasium's MuJoCo envs and dm_control both render through a `mujoco.Renderer`; rendering
through our own renderer gives every env the same camera choice, frame size and quality
switches, and lets a reward model see the same pixels whatever the env family.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from tadpol.envs.gl import preload_before_gl, require_gl
from tadpol.errors import TadpolError, choices_error

QUALITIES = ("fast", "smooth", "full")


def parse_size(size) -> tuple[int, int]:
    """`64` -> (64, 64); `(h, w)` or `"HxW"` -> (h, w); anything not positive is refused."""
    if isinstance(size, str):
        parts = size.lower().split("x")
        try:
            size = tuple(int(p) for p in parts) if len(parts) > 1 else int(parts[0])
        except ValueError:
            raise TadpolError(f"frame size {size!r} is not N or HxW with positive integers") from None
    if isinstance(size, (int, np.integer)):
        height = width = int(size)
    else:
        try:
            height, width = (int(s) for s in size)
        except (TypeError, ValueError):
            raise TadpolError(f"frame size {size!r} is not N or (height, width)") from None
    if height <= 0 or width <= 0:
        raise TadpolError(f"frame size must be positive, got {height}x{width}")
    if height > 4096 or width > 4096:
        raise TadpolError(f"frame size {height}x{width} exceeds 4096 on a side")
    return height, width


@dataclass(frozen=True)
class OrbitView:
    """A viewer-style camera: looks at `lookat` from `distance`, or follows `track_body`.

    Gymnasium's envs without a named camera (InvertedDoublePendulum) render from a fixed orbit
    view like this one; a tracked orbit keeps a moving agent in frame.
    """

    distance: float
    lookat: tuple[float, float, float] = (0.0, 0.0, 0.0)
    elevation: float = -20.0
    azimuth: float = 90.0
    track_body: int | None = None
    # The azimuth counts from the tracked body's heading: the camera turns with the body, so it
    # keeps one side of it in view whichever way it faces (a posture seen from the front is a
    # thin upright shape whatever the posture).
    follow_heading: bool = False

    def heading_azimuth(self, data) -> float:
        """`azimuth` plus the tracked body's heading (degrees): the horizontal direction of its x
        axis plus that of its y axis turned back 90 degrees, so that pitching up (short x) or
        rolling over (short y) still leaves a heading."""
        frame = data.xmat[self.track_body].reshape(3, 3)
        forward = frame[:2, 0] + np.array([frame[1, 1], -frame[0, 1]])
        return self.azimuth + float(np.degrees(np.arctan2(forward[1], forward[0])))

    def to_mjv(self) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        if self.track_body is None:
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        else:
            cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            cam.trackbodyid = self.track_body
        cam.distance = self.distance
        cam.elevation = self.elevation
        cam.azimuth = self.azimuth
        cam.lookat[:] = self.lookat
        return cam


@dataclass
class FrameRenderer:
    """Renders `uint8 [H, W, 3]` frames of an (MjModel, MjData) pair from one camera.

    `views` maps the env's camera names to either a model camera (its name in the XML) or an
    OrbitView; the renderer is created lazily so an env that never renders costs nothing.
    """

    model: mujoco.MjModel
    size: tuple[int, int]
    camera: str
    views: dict
    quality: str = "fast"
    _renderer: mujoco.Renderer | None = field(default=None, init=False, repr=False)
    _camera: object = field(default=None, init=False, repr=False)

    def __post_init__(self):
        if self.quality not in QUALITIES:
            raise choices_error("render quality", self.quality, QUALITIES)
        if self.camera not in self.views:
            raise choices_error("camera", self.camera, list(self.views))
        view = self.views[self.camera]
        if isinstance(view, OrbitView):
            self._camera = view.to_mjv()
        else:
            cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, view)
            if cam_id < 0:
                raise choices_error("camera", self.camera, list(self.views))
            self._camera = cam_id
        height, width = self.size
        # The offscreen buffer must hold the frame; raising it only affects this model's context.
        self.model.vis.global_.offwidth = max(int(self.model.vis.global_.offwidth), width)
        self.model.vis.global_.offheight = max(int(self.model.vis.global_.offheight), height)
        if self.quality != "full":
            # Model-level switches keep a shadow map from being allocated at all.
            self.model.light_castshadow[:] = 0
            self.model.mat_reflectance[:] = 0.0
        if self.quality == "fast":
            self.model.vis.quality.offsamples = 0

    def _ensure(self) -> mujoco.Renderer:
        if self._renderer is None:
            require_gl()
            preload_before_gl()
            height, width = self.size
            self._renderer = mujoco.Renderer(self.model, height=height, width=width)
            if self.quality != "full":
                flags = self._renderer.scene.flags
                flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
                flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        return self._renderer

    def render(self, data: mujoco.MjData) -> np.ndarray:
        renderer = self._ensure()
        view = self.views[self.camera]
        if isinstance(view, OrbitView) and view.follow_heading:
            self._camera.azimuth = view.heading_azimuth(data)
        renderer.update_scene(data, camera=self._camera)
        return renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
