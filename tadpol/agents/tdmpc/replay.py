"""Replay of fixed-length sequences (B x T) that never cross an episode boundary.

RLlib's EpisodeReplayBuffer draws B x T windows that run across episode ends (DreamerV3 masks them
with is_first); TD-MPC's consistency and TD losses want H contiguous steps of one episode. This
buffer is a ring of agent-step slots:

    obs[i], action[i], reward[i], terminated[i]     o_t, a_t, r_t, done_t (step t of a segment)

Each chunk of an episode is written as one contiguous *segment* of n transitions into n + 1
slots (the last slot holds only the final observation), prefixed by the episode's previous H - 1
steps, so that the windows crossing from one chunk into the next are stored (once) too. Chunks
shorter than `flush_steps` (default H) wait in a staging area for the episode's next chunk.
A start slot i is valid when slots i .. i+H belong to one segment; writing over slots
invalidates the starts whose windows touch them. `sample(B, H)` draws valid starts
uniformly (TD-MPC v1 prioritises by TD error; TD-MPC2 samples uniformly, as here).

Chunks come from RLlib's SingleAgentEpisode objects (possibly cut across `sample()` calls: the
same episode id continues where the last chunk stopped).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class _Staged:
    obs: list = field(default_factory=list)       # arrays (n_k + 1, D) per chunk, first obs shared
    actions: list = field(default_factory=list)
    rewards: list = field(default_factory=list)
    steps: int = 0
    next_t: int = 0


class SequenceReplay:
    """Ring buffer of episode segments; uniform sampling of H-step windows (module docstring)."""

    def __init__(self, capacity: int, obs_dim: int, action_dim: int, horizon: int,
                 seed: int | None = None, flush_steps: int | None = None):
        self.capacity = int(capacity)
        self.horizon = int(horizon)
        self.flush_steps = max(int(flush_steps or 0), self.horizon)
        self.obs = np.zeros((self.capacity, obs_dim), np.float32)
        self.actions = np.zeros((self.capacity, action_dim), np.float32)
        self.rewards = np.zeros(self.capacity, np.float32)
        self.terminated = np.zeros(self.capacity, np.float32)
        self.valid = np.zeros(self.capacity, bool)
        self.head = 0          # next slot to write
        self.size = 0          # slots holding data
        self.transitions_added = 0
        self._staged: dict[str, _Staged] = {}
        self._rng = np.random.default_rng(seed)

    # --- adding ---------------------------------------------------------------------------------

    def add_episodes(self, episodes) -> int:
        """Add RLlib SingleAgentEpisode chunks; returns the number of transitions added."""
        added = 0
        for episode in episodes:
            n = len(episode)
            if n == 0:
                continue
            obs = np.asarray(episode.get_observations(), np.float32)
            actions = np.asarray(episode.get_actions(), np.float32)
            rewards = np.asarray(episode.get_rewards(), np.float32)
            self.add_chunk(str(episode.id_), int(episode.t_started), obs, actions, rewards,
                           terminated=bool(episode.is_terminated), done=bool(episode.is_done))
            added += n
        return added

    def add_chunk(self, episode_id: str, t_started: int, obs: np.ndarray, actions: np.ndarray,
                  rewards: np.ndarray, terminated: bool, done: bool) -> None:
        """One chunk of an episode: obs (n+1, D) = o_t0..o_t0+n, actions/rewards (n, ...)."""
        n = len(actions)
        if obs.shape[0] != n + 1:
            raise ValueError(f"a chunk of {n} steps needs {n + 1} observations, got {obs.shape[0]}")
        staged = self._staged.get(episode_id)
        if staged is None or staged.next_t != t_started:
            if len(self._staged) >= 4096:  # episodes abandoned by a reset: forget the oldest
                self._staged.pop(next(iter(self._staged)))
            staged = self._staged[episode_id] = _Staged(next_t=t_started)
        staged.obs.append(obs if not staged.obs else obs[1:])
        staged.actions.append(actions)
        staged.rewards.append(rewards)
        staged.steps += n
        staged.next_t = t_started + n
        self.transitions_added += n
        if done or staged.steps >= self.flush_steps:
            self._flush(episode_id, terminated=terminated and done)
        if done:
            del self._staged[episode_id]

    def _flush(self, episode_id: str, terminated: bool) -> None:
        """Write the staged steps as a segment if it holds a window; keep its last H - 1 steps
        staged, so the windows that cross into the next chunk start in the next segment (each
        window is stored exactly once; the H - 1 steps are stored twice)."""
        staged = self._staged[episode_id]
        if staged.steps < self.horizon:
            return
        obs = np.concatenate(staged.obs)
        actions = np.concatenate(staged.actions)
        rewards = np.concatenate(staged.rewards)
        self._write(obs, actions, rewards, terminated)
        keep = self.horizon - 1
        staged.obs = [obs[len(obs) - keep - 1:]]
        staged.actions = [actions[len(actions) - keep:]] if keep else []
        staged.rewards = [rewards[len(rewards) - keep:]] if keep else []
        staged.steps = keep

    def _write(self, obs, actions, rewards, terminated: bool) -> None:
        n = len(actions)
        if n + 1 > self.capacity:  # keep the newest part
            obs, actions, rewards = obs[-self.capacity:], actions[-(self.capacity - 1):], rewards[-(self.capacity - 1):]
            n = len(actions)
        slots = (self.head + np.arange(n + 1)) % self.capacity
        # Starts whose windows touch the overwritten slots are no longer valid.
        touched = (self.head - self.horizon + np.arange(n + 1 + self.horizon)) % self.capacity
        self.valid[touched] = False
        self.obs[slots] = obs
        self.actions[slots[:n]] = actions
        self.rewards[slots[:n]] = rewards
        self.terminated[slots[:n]] = 0.0
        if terminated:
            self.terminated[slots[n - 1]] = 1.0
        self.actions[slots[n]] = 0.0
        self.rewards[slots[n]] = 0.0
        self.terminated[slots[n]] = 0.0
        if n >= self.horizon:
            self.valid[slots[: n - self.horizon + 1]] = True
        self.head = int((self.head + n + 1) % self.capacity)
        self.size = min(self.size + n + 1, self.capacity)

    # --- sampling -------------------------------------------------------------------------------

    @property
    def num_starts(self) -> int:
        return int(self.valid.sum())

    def __len__(self) -> int:
        return self.size

    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        """B windows of H steps: obs (B, H+1, D), actions/rewards/terminateds (B, H, ...)."""
        starts = np.flatnonzero(self.valid)
        if len(starts) == 0:
            raise ValueError("the replay holds no complete sequence yet")
        idx = starts[self._rng.integers(0, len(starts), size=int(batch_size))]
        window = (idx[:, None] + np.arange(self.horizon + 1)) % self.capacity
        steps = window[:, :-1]
        return {"obs": self.obs[window], "actions": self.actions[steps],
                "rewards": self.rewards[steps], "terminateds": self.terminated[steps]}

    # --- checkpoints ----------------------------------------------------------------------------

    def get_state(self) -> dict:
        used = slice(0, self.size)
        return {"obs": self.obs[used].copy(), "actions": self.actions[used].copy(),
                "rewards": self.rewards[used].copy(), "terminated": self.terminated[used].copy(),
                "valid": self.valid[used].copy(), "head": self.head, "size": self.size,
                "transitions_added": self.transitions_added,
                "rng": self._rng.bit_generator.state}

    def set_state(self, state: dict) -> None:
        n = int(state["size"])
        if n > self.capacity:
            raise ValueError(f"replay state holds {n} slots, capacity is {self.capacity}")
        for name in ("obs", "actions", "rewards", "terminated", "valid"):
            getattr(self, name)[:n] = state[name]
        self.head, self.size = int(state["head"]), n
        self.transitions_added = int(state["transitions_added"])
        self._rng.bit_generator.state = state["rng"]
        self._staged.clear()
