"""The env runner TD-MPC samples with: RLlib's SingleAgentEnvRunner, reached through tadpol.

Why a subclass at all: a remote env runner is a fresh Ray worker that imports the actor's class
first. With `MUJOCO_GL=egl` inherited from the driver, `import ray.rllib...` pulls in dm_control,
which loads EGL (Mesa's LLVM); tadpol.envs then imports triton (another LLVM) and the worker
segfaults (see tadpol.envs.gl.preload_before_gl). Naming a class of this package makes the worker
import `tadpol.envs` (triton first, then GL) before anything of RLlib. Behaviour is unchanged.
"""

import tadpol.envs  # noqa: F401  (triton before GL: must precede every ray.rllib import)
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner


class TDMPCEnvRunner(SingleAgentEnvRunner):
    """SingleAgentEnvRunner, imported in the safe order (module docstring)."""
