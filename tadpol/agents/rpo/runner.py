"""A lean single-agent env runner: RLlib's episodes and callbacks, without per-step connectors.

RLlib's SingleAgentEnvRunner passes every env step through two connector pipelines, a module
forward on a batch dict, and episode `add_env_step` bookkeeping: ~1 ms per step here, more than
the physics and the network together. `FastEnvRunner` keeps its contract (it returns the same
SingleAgentEpisode chunks, keeps RLlib's episode metrics, checkpoints through `get_state`, makes
the `on_sample_end` callback) and replaces the inner loop:

    obs (normalised) -> module.act() (numpy in, numpy out) -> clip to the action box -> env.step
    per step: python lists only; per chunk: one SingleAgentEpisode built from the lists

The observation normaliser (CleanRL: normalise, then clip to +-10) is applied as observations
arrive, so episodes store what the policy saw; its statistics move only while exploring.
The reward normaliser runs after the `on_sample_end` callbacks, on whatever rewards they left
(the env's, or the text rewards the relabeller wrote), so the learner always sees normalised
rewards. Both normalisers are part of this runner's state and so of every Algorithm checkpoint,
with the count of the seeded episode ids (`EpisodeIds`: the reward noise is keyed by them).

Only `on_environment_created` and `on_sample_end` callbacks are made (no per-episode ones), and
only num_env_runners=0 (this local runner samples) is supported: the normaliser statistics are
not merged across runners.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from ray.rllib.core.columns import Columns
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner
from ray.rllib.env.single_agent_episode import SingleAgentEpisode
from ray.rllib.utils.metrics import WEIGHTS_SEQ_NO

from tadpol.agents.normalize import ObsNormalizer, RewardNormalizer
from tadpol.agents.relabel import EpisodeIds, write_rewards

NORMALIZERS_STATE = "tadpol_normalizers"


@dataclass
class _Chunk:
    """One env's episode data since the last cut, as python lists."""

    id_: str
    t_started: int
    obs: list = field(default_factory=list)
    infos: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    rewards: list = field(default_factory=list)
    logp: list = field(default_factory=list)
    dist_inputs: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.actions)

    def continuation(self) -> _Chunk:
        return _Chunk(self.id_, self.t_started + len(self), [self.obs[-1]], [self.infos[-1]])


class FastEnvRunner(SingleAgentEnvRunner):
    """See the module docstring. Settings come from the RPOConfig (`config.normalization`)."""

    def __init__(self, *, config, **kwargs):
        super().__init__(config=config, **kwargs)
        if self.env is not None:
            shape = self.env.single_observation_space.shape
            space = self.env.single_action_space
            self._low = np.asarray(space.low, np.float32)
            self._high = np.asarray(space.high, np.float32)
        else:
            shape = ()
        self.obs_normalizer = ObsNormalizer(
            shape, clip=getattr(config, "observation_clip", 10.0),
            enabled=getattr(config, "normalize_observations", False))
        self.reward_normalizer = RewardNormalizer(
            config.gamma, clip=getattr(config, "reward_clip", 10.0),
            enabled=getattr(config, "normalize_rewards", False))
        seed = self._seed if self._seed is not None else None
        self._rng = np.random.default_rng(seed)
        self._chunks: list[_Chunk | None] = [None] * self.num_envs
        self._episode_ids = EpisodeIds(config, self.worker_index)
        # Episode id -> vector slot of the chunks the last sample() returned (episodes are
        # slotted objects: no attribute of ours can ride on them).
        self._env_index: dict[str, int] = {}

    @property
    def sub_envs(self) -> list:
        """The gymnasium envs this runner steps (one per vector slot)."""
        return self.env.unwrapped.envs

    # --- sampling -------------------------------------------------------------------------------

    def sample(self, *, num_timesteps=None, num_episodes=None, explore=None, random_actions=False,
               force_reset=False):
        episodes = super().sample(num_timesteps=num_timesteps, num_episodes=num_episodes,
                                  explore=explore, random_actions=random_actions,
                                  force_reset=force_reset)
        if self.reward_normalizer.enabled and not self.config.in_evaluation:
            self._normalize_rewards(episodes)
        return episodes

    def _normalize_rewards(self, episodes) -> None:
        # Chunks come env by env in time order within one sample() call (see _sample).
        for episode in episodes:
            env_index = self._env_index.get(episode.id_, 0)
            write_rewards(episode, self.reward_normalizer.normalize(
                episode.get_rewards(), terminated_at_end=episode.is_terminated,
                env_index=env_index))

    def _reset_env(self, index: int, seed=None, update: bool = True) -> None:
        obs, info = self.sub_envs[index].reset(seed=seed)
        norm = self.obs_normalizer(np.asarray(obs)[None], update=update)[0]
        self._chunks[index] = _Chunk(self._episode_ids.next(), 0, [norm], [info])

    def _sample(self, *, num_timesteps=None, num_episodes=None, explore: bool,
                random_actions: bool = False, force_reset: bool = False):
        update = bool(explore) and not self.config.in_evaluation
        if force_reset or num_episodes is not None or self._needs_initial_reset:
            for i in range(self.num_envs):
                seed = (self._seed + i) if (self._needs_initial_reset and self._seed is not None) else None
                self._reset_env(i, seed, update)
            self._needs_initial_reset = False
        if num_episodes is not None:
            self._needs_initial_reset = True  # the next timestep-sample starts fresh episodes

        envs, chunks, module = self.sub_envs, self._chunks, self.module
        action_space = self.env.single_action_space
        seq_no = self._weights_seq_no
        done_chunks: list[tuple[int, _Chunk, bool, bool]] = []
        ts = eps = 0
        while (ts < num_timesteps) if num_timesteps is not None else (eps < num_episodes):
            obs = np.stack([c.obs[-1] for c in chunks])
            if random_actions or module is None:
                actions = np.stack([action_space.sample() for _ in envs]).astype(np.float32)
                logp = np.zeros(len(envs), np.float32)
                dist_inputs = np.zeros((len(envs), 2 * actions.shape[1]), np.float32)
            else:
                actions, logp, dist_inputs = module.act(obs, explore, self._rng)
            env_actions = np.clip(actions, self._low, self._high)
            steps = [env.step(a) for env, a in zip(envs, env_actions)]
            next_obs = self.obs_normalizer(np.stack([s[0] for s in steps]), update=update)
            for i, (chunk, (_, reward, terminated, truncated, info)) in enumerate(zip(chunks, steps)):
                chunk.actions.append(actions[i])
                chunk.rewards.append(float(reward))
                chunk.logp.append(logp[i])
                chunk.dist_inputs.append(dist_inputs[i])
                chunk.obs.append(next_obs[i])
                chunk.infos.append(info)
                ts += 1
                if terminated or truncated:
                    done_chunks.append((i, chunk, bool(terminated), bool(truncated)))
                    eps += 1
                    self._reset_env(i, None, update)
                    if num_episodes is not None and eps >= num_episodes:
                        break

        done = [self._episode(c, term, trunc, seq_no) for i, c, term, trunc in done_chunks]
        ongoing = []
        if num_timesteps is not None:
            for i, chunk in enumerate(chunks):
                if len(chunk) == 0:
                    continue
                episode = self._episode(chunk, False, False, seq_no)
                self._ongoing_episodes_for_metrics[episode.id_].append(episode)
                ongoing.append((episode, i))
                chunks[i] = chunk.continuation()
        self._done_episodes_for_metrics.extend(done)
        self._log_env_steps(metric=self._metrics_num_env_steps_sampled, num_steps=ts)
        self._increase_sampled_metrics(ts, len(done))
        # Time order per env: that env's done chunks in the order they ended, then its ongoing
        # chunk (a stable sort by slot keeps it).
        self._env_index = {c.id_: i for i, c, _, _ in done_chunks}
        self._env_index.update({e.id_: i for e, i in ongoing})
        episodes = done + [e for e, _ in ongoing]
        episodes.sort(key=lambda e: self._env_index[e.id_])
        return episodes

    def _episode(self, chunk: _Chunk, terminated: bool, truncated: bool,
                 seq_no: int) -> SingleAgentEpisode:
        n = len(chunk)
        episode = SingleAgentEpisode(
            chunk.id_,
            observations=chunk.obs, infos=chunk.infos, actions=chunk.actions,
            rewards=chunk.rewards, terminated=terminated, truncated=truncated,
            extra_model_outputs={
                Columns.ACTION_LOGP: chunk.logp,
                Columns.ACTION_DIST_INPUTS: chunk.dist_inputs,
                WEIGHTS_SEQ_NO: [seq_no] * n,
            },
            t_started=chunk.t_started, len_lookback_buffer=0,
            observation_space=self.env.single_observation_space,
            action_space=self.env.single_action_space,
        )
        return episode.to_numpy() if self.episodes_to_numpy else episode

    # --- deterministic evaluation on a separate env ---------------------------------------------

    def evaluate(self, num_episodes: int, seed: int, env=None) -> list[dict]:
        """Run `num_episodes` episodes with the deterministic policy (a = mu) and frozen
        normalisers on `env` (default: a fresh env from the runner's creator, no rendering).
        Returns one dict per episode: the env's last-step info (gt metrics) and the length."""
        own = env is None
        if own:
            env = self._make_eval_env()
        results = []
        try:
            for k in range(num_episodes):
                obs, info = env.reset(seed=seed + k)
                done = False
                while not done:
                    norm = self.obs_normalizer(np.asarray(obs)[None], update=False)
                    action, _, _ = self.module.act(norm, False, self._rng)
                    obs, _, terminated, truncated, info = env.step(
                        np.clip(action[0], self._low, self._high))
                    done = terminated or truncated
                results.append({k2: v for k2, v in info.items() if k2.startswith("episode_")})
        finally:
            if own:
                env.close()
        return results

    def _make_eval_env(self):
        from ray.tune.registry import ENV_CREATOR, _global_registry

        creator = _global_registry.get(ENV_CREATOR, self.config.env)
        env_config = dict(self.config.env_config)
        # Evaluation reports the ground truth: no frames or states for a text reward.
        env_config["render"] = False
        env_config["state"] = False
        return creator(env_config)

    # --- state ----------------------------------------------------------------------------------

    def get_state(self, components=None, *, not_components=None, **kwargs):
        state = super().get_state(components, not_components=not_components, **kwargs)
        state[NORMALIZERS_STATE] = {
            "obs": self.obs_normalizer.get_state(),
            "reward": self.reward_normalizer.get_state(),
            "rng": self._rng.bit_generator.state,
            "episodes_started": self._episode_ids.count,
        }
        return state

    def set_state(self, state) -> None:
        super().set_state(state)
        if NORMALIZERS_STATE in state:
            saved = state[NORMALIZERS_STATE]
            self.obs_normalizer.set_state(saved["obs"])
            self.reward_normalizer.set_state(saved["reward"])
            self._rng.bit_generator.state = saved["rng"]
            self._episode_ids.count = saved.get("episodes_started", 0)
