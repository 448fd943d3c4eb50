"""Running normalisers for observations and rewards, as CleanRL's Gym wrappers compute them.

Pure numpy, no RLlib: the env runner owns one of each, applies them while it samples, and puts
their state in its checkpoint (see `tadpol.agents.rpo.runner`).

    obs:    o' = clip((o - mean) / sqrt(var + 1e-8), -10, 10), statistics of every observation seen
    reward: r' = clip(r / sqrt(Var[G] + 1e-8), -10, 10),   G_t = gamma * G_{t-1} * (1 - term) + r_t

`RunningMeanStd` merges batch moments (Chan et al.) starting from mean 0, var 1, count 1e-4, the
same start as Gym's. The return G_t restarts after a termination, not after a truncation (the
gymnasium 0.29 wrapper CleanRL runs on also ignores truncation; it restarts one step earlier, at
the terminal step itself, which only changes that step's contribution to Var[G]).
"""

from __future__ import annotations

import numpy as np


class RunningMeanStd:
    """Mean and (population) variance of every sample seen, merged batch by batch."""

    def __init__(self, shape=(), epsilon: float = 1e-4):
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = float(epsilon)

    def update(self, batch: np.ndarray) -> None:
        """Merge a batch [N, *shape] of samples."""
        batch = np.asarray(batch, np.float64)
        self.merge(batch.mean(axis=0), batch.var(axis=0), batch.shape[0])

    def merge(self, batch_mean, batch_var, batch_count: float) -> None:
        delta = batch_mean - self.mean
        total = self.count + batch_count
        self.mean = self.mean + delta * batch_count / total
        m2 = self.var * self.count + batch_var * batch_count + delta**2 * self.count * batch_count / total
        self.var = m2 / total
        self.count = total

    def get_state(self) -> dict:
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": self.count}

    def set_state(self, state: dict) -> None:
        self.mean = np.array(state["mean"], np.float64)
        self.var = np.array(state["var"], np.float64)
        self.count = float(state["count"])


class ObsNormalizer:
    """Observation normalisation with clipping; `update=False` freezes the statistics (evaluation)."""

    def __init__(self, shape, clip: float = 10.0, epsilon: float = 1e-8, enabled: bool = True):
        self.rms = RunningMeanStd(shape)
        self.clip = float(clip)
        self.epsilon = float(epsilon)
        self.enabled = enabled

    def __call__(self, obs: np.ndarray, update: bool = True) -> np.ndarray:
        """obs [N, *shape] -> normalised float32 [N, *shape]."""
        obs = np.asarray(obs)
        if not self.enabled:
            return obs.astype(np.float32, copy=False)
        if update:
            self.rms.update(obs)
        out = (obs - self.rms.mean) / np.sqrt(self.rms.var + self.epsilon)
        return np.clip(out, -self.clip, self.clip).astype(np.float32)

    def get_state(self) -> dict:
        return self.rms.get_state()

    def set_state(self, state: dict) -> None:
        self.rms.set_state(state)


class RewardNormalizer:
    """Scales each env's rewards by the running std of its discounted return, then clips.

    One return accumulator per env stream (`env_index`), one shared variance: rewards must be fed
    in time order per stream (`normalize(rewards, terminated_last, env_index)` per episode chunk).
    """

    def __init__(self, gamma: float, clip: float = 10.0, epsilon: float = 1e-8, enabled: bool = True):
        self.gamma = float(gamma)
        self.clip = float(clip)
        self.epsilon = float(epsilon)
        self.enabled = enabled
        self.rms = RunningMeanStd(())
        self.returns: dict[int, float] = {}

    def normalize(self, rewards: np.ndarray, terminated_at_end: bool, env_index: int = 0) -> np.ndarray:
        """One chunk of one env's rewards, in order; the last step terminates the episode iff
        `terminated_at_end`. Returns float32 rewards of the same length."""
        rewards = np.asarray(rewards, np.float64)
        if not self.enabled:
            return rewards.astype(np.float32)
        g = self.returns.get(env_index, 0.0)
        gamma = self.gamma
        out = np.empty(len(rewards), np.float64)
        mean, var, count = float(self.rms.mean), float(self.rms.var), self.rms.count
        for i, r in enumerate(rewards.tolist()):
            g = g * gamma + r
            # Merge one sample (batch var 0): the scalar form of RunningMeanStd.merge.
            total = count + 1.0
            delta = g - mean
            mean += delta / total
            var = (var * count + delta * delta * count / total) / total
            count = total
            out[i] = r / np.sqrt(var + self.epsilon)
        self.rms.mean, self.rms.var, self.rms.count = np.float64(mean), np.float64(var), count
        self.returns[env_index] = 0.0 if terminated_at_end else g
        return np.clip(out, -self.clip, self.clip).astype(np.float32)

    def get_state(self) -> dict:
        return {"rms": self.rms.get_state(), "returns": dict(self.returns)}

    def set_state(self, state: dict) -> None:
        self.rms.set_state(state["rms"])
        self.returns = {int(k): float(v) for k, v in state["returns"].items()}
