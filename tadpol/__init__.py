"""Text-Aware Diffusion Policies: reinforcement learning from a text prompt.

Frames an agent renders are scored by a frozen text-conditioned model (a text-to-image diffusion
model's noise-prediction error, CLIP similarity, ...), and the score is the agent's reward.
"""

__version__ = "0.1.0"


def _preload_triton() -> None:
    # Importing triton after a software EGL context exists crashes the process (Mesa's LLVM and
    # triton's own clash), and EGL can come up early: `import ray.rllib` imports dm_control, which
    # opens EGL when MUJOCO_GL=egl. Any `import tadpol...` runs this first. See
    # tadpol.envs.gl.preload_before_gl.
    from tadpol.envs.gl import preload_before_gl

    preload_before_gl()


_preload_triton()
