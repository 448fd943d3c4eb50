"""Environments: Gymnasium MuJoCo tasks and DeepMind Control's dog, rendered headless and fast.

    env = tadpol.envs.make("hopper", size=64, render=True)
    obs, info = env.reset(seed=0)
    obs, r, terminated, truncated, info = env.step(env.action_space.sample())
    info["frame"], info["x_velocity"]
"""

from tadpol.envs.gl import ensure_headless_gl, preload_before_gl

# MuJoCo fixes its GL backend when it is first imported: choose one before anything imports it.
# If no backend works, envs still build and step; rendering then raises the install hint.
try:
    GL_BACKEND = ensure_headless_gl()
except ValueError as _error:  # TadpolError
    GL_BACKEND = None
    GL_ERROR = str(_error)
# Before any GL context exists (ours, or dm_control's own): see preload_before_gl.
preload_before_gl()

from tadpol.envs.base import EnvOptions, TadpolEnv  # noqa: E402
from tadpol.envs.registry import ENV_NAMES, ENVS, entry, make, register_gymnasium, register_rllib  # noqa: E402

register_gymnasium()

__all__ = ["ENV_NAMES", "ENVS", "EnvOptions", "TadpolEnv", "entry", "make", "register_rllib",
           "GL_BACKEND"]
