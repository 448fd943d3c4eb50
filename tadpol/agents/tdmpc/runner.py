"""The env runner TD-MPC samples with: RLlib's SingleAgentEnvRunner, reached through tadpol.

Why a subclass at all: a remote env runner is a fresh Ray worker that imports the actor's class
first. With `MUJOCO_GL=egl` inherited from the driver, `import ray.rllib...` pulls in dm_control,
which loads EGL (Mesa's LLVM); tadpol.envs then imports triton (another LLVM) and the worker
segfaults (see tadpol.envs.gl.preload_before_gl). Naming a class of this package makes the worker
import `tadpol.envs` (triton first, then GL) before anything of RLlib.

One change of behaviour: new episodes get seeded ids (`tadpol.agents.relabel.EpisodeIds`) instead
of random uuids, because the text reward's source noise is keyed by the episode id; their count
is part of the runner's state, so of every checkpoint.
"""

import tadpol.envs  # noqa: F401  (triton before GL: must precede every ray.rllib import)

# isort: split
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner
from ray.rllib.env.single_agent_episode import SingleAgentEpisode

from tadpol.agents.relabel import EpisodeIds

EPISODE_IDS_STATE = "tadpol_episodes_started"


class TDMPCEnvRunner(SingleAgentEnvRunner):
    """SingleAgentEnvRunner, imported in the safe order, with seeded episode ids (module docstring)."""

    def __init__(self, *, config, **kwargs):
        # Before super(): RLlib's constructor may already create the first episodes.
        self._episode_ids = EpisodeIds(config, kwargs.get("worker_index"))
        super().__init__(config=config, **kwargs)

    def _new_episode(self, env_index, episodes=None):
        # RLlib's own _new_episode with an id_ of ours (SingleAgentEpisode's default is a uuid).
        episodes = episodes if episodes is not None else self._ongoing_episodes
        episodes[env_index] = SingleAgentEpisode(
            id_=self._episode_ids.next(),
            observation_space=self.env.single_observation_space,
            action_space=self.env.single_action_space,
        )
        self._make_on_episode_callback("on_episode_created", env_index, episodes)

    def get_state(self, components=None, *, not_components=None, **kwargs):
        state = super().get_state(components, not_components=not_components, **kwargs)
        state[EPISODE_IDS_STATE] = self._episode_ids.count
        return state

    def set_state(self, state) -> None:
        super().set_state(state)
        if EPISODE_IDS_STATE in state:
            self._episode_ids.count = state[EPISODE_IDS_STATE]
