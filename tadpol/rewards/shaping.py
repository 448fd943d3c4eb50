"""Shaping terms added to the text reward, per episode (they need the episode's history).

Variance penalty (paper A.2):  r_t = a_t - c1 * exp(-c2 * Var(a_0..a_t))
  a_t are the episode's alignment scores (the text rewards) up to and including step t; Var is
  the population variance (divide by the count; 0 at t = 0, so the first step pays the full c1).
  A policy that stops moving, or a prompt the model cannot align, keeps Var low and pays c1.
  The paper does not say when the penalty starts; `variance_warmup` = W lets an episode score W
  rewards before it applies (steps t < W pay nothing), since a variance of a few rewards says
  nothing yet about whether the episode moves.
Velocity bonus (paper B.4):   + w * clip(|v_x|, 0.2, 1.0)
  v_x the horizontal speed (either direction); the paper adds it unscaled (w = 1).

PPO fragments cut episodes, so the penalty is computed incrementally: `EpisodeHistory` carries
the running count, mean and M2 (Welford) across fragments, and applying the shaping to two
fragments in turn equals applying it to the whole episode at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tadpol.errors import TadpolError

VELOCITY_BOUNDS = (0.2, 1.0)


@dataclass(frozen=True)
class EpisodeHistory:
    """Running statistics of one episode's alignment scores so far (Welford)."""

    count: int = 0
    mean: float = 0.0
    m2: float = 0.0   # sum of squared deviations from the mean

    @property
    def variance(self) -> float:
        return self.m2 / self.count if self.count else 0.0


def running_variance(scores: np.ndarray,
                     history: EpisodeHistory = EpisodeHistory()) -> tuple[np.ndarray, EpisodeHistory]:
    """Population variance of (history + scores[:t+1]) for every t, and the history after the last score."""
    var = np.empty(len(scores), dtype=np.float64)
    n, mean, m2 = history.count, history.mean, history.m2
    for i, x in enumerate(np.asarray(scores, dtype=np.float64)):
        n += 1
        delta = x - mean
        mean += delta / n
        m2 += delta * (x - mean)
        var[i] = m2 / n
    return var, EpisodeHistory(n, mean, m2)


def variance_penalty(scores: np.ndarray, c1: float, c2: float,
                     history: EpisodeHistory = EpisodeHistory(), warmup: int = 0) -> tuple[np.ndarray, EpisodeHistory]:
    """c1 * exp(-c2 * Var(a_<=t)) per step (the amount subtracted; 0 for the episode's steps
    t < warmup), and the updated history."""
    var, new_history = running_variance(scores, history)
    penalty = c1 * np.exp(-c2 * var)
    step = history.count + np.arange(len(penalty))  # each score's step within its episode
    penalty[step < warmup] = 0.0
    return penalty, new_history


def velocity_bonus(velocities: np.ndarray) -> np.ndarray:
    """clip(|v_x|, 0.2, 1.0) per step: horizontal speed in any direction, bounded."""
    return np.clip(np.abs(np.asarray(velocities, dtype=np.float64)), *VELOCITY_BOUNDS)


@dataclass(frozen=True)
class ShapingSpec:
    """Weights of the shaping terms; all off by default (the paper's main runs use none)."""

    c1: float = 0.0
    """variance penalty scale c1 (paper A.2, which publishes no value; 0 = off)"""
    c2: float = 1.0
    """variance penalty sharpness c2: the penalty is c1 * exp(-c2 * Var(r_<=t))"""
    velocity_weight: float = 0.0
    """weight of the bounded horizontal speed bonus (paper B.4 adds it with 1; 0 = off)"""
    variance_warmup: int = 0
    """rewards an episode scores before the variance penalty applies (the paper says nothing; 0:
    from the first step, where the variance of one reward is 0 and the full c1 is paid)"""

    def __post_init__(self):
        for name in ("c1", "c2", "velocity_weight"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0 or not np.isfinite(v):
                raise TadpolError(f"shaping {name} must be a non-negative finite number, got {v!r}")
        w = self.variance_warmup
        if isinstance(w, bool) or not isinstance(w, int) or w < 0:
            raise TadpolError(f"shaping variance_warmup must be a non-negative whole number of steps, got {w!r}")

    @property
    def enabled(self) -> bool:
        return self.c1 > 0 or self.velocity_weight > 0

    def apply(self, text_rewards, velocities=None,
              history: EpisodeHistory = EpisodeHistory()) -> tuple[np.ndarray, EpisodeHistory]:
        """Shaped rewards float32 [T] for one episode fragment, and the history to pass to the next.

        text_rewards: the fragment's alignment scores, in order; velocities: horizontal speeds, same
        length (needed only when velocity_weight > 0); history: what the episode's earlier fragments
        returned (the default starts a new episode).
        """
        a = np.asarray(text_rewards, dtype=np.float64)
        if a.ndim != 1:
            raise TadpolError(f"text rewards must be 1-D (one episode fragment), got shape {a.shape}")
        out = a.copy()
        penalty, new_history = variance_penalty(a, self.c1, self.c2, history, self.variance_warmup)
        if self.c1 > 0:
            out -= penalty
        if self.velocity_weight > 0:
            if velocities is None:
                raise TadpolError("the velocity shaping term needs the horizontal velocities of the steps")
            v = np.asarray(velocities, dtype=np.float64)
            if v.shape != a.shape:
                raise TadpolError(f"velocities have shape {v.shape} but text rewards {a.shape}")
            out += self.velocity_weight * velocity_bonus(v)
        return out.astype(np.float32), new_history
