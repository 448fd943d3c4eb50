"""One row of metrics per training iteration, written to the run folder and to TensorBoard.

    RUN_DIR/metrics.jsonl    one JSON object per iteration (and per evaluation, `eval/...` keys)
    RUN_DIR/tb/              TensorBoard events, the same numbers under grouped names

Names are stable and grouped like CleanRL's: `charts/...` (returns, lengths, distances,
throughput), `losses/...` (the learner's), `eval/...` (deterministic evaluation episodes).
Ground-truth numbers are always there; text-reward numbers only in text-reward runs.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np


@dataclass
class SampleStats:
    """What the relabeller saw since the last `drain()`: steps, rewards, finished episodes."""

    steps: int = 0
    gt_reward_sum: float = 0.0
    text_reward_sum: float = 0.0
    frames_scored: int = 0
    score_seconds: float = 0.0
    score_calls: int = 0
    episodes: list = field(default_factory=list)  # one dict per finished episode

    def drain(self) -> SampleStats:
        out = replace(self)  # every field, so a new one cannot be left behind
        self.__init__()
        return out


LOSS_KEYS = {"policy_loss": "losses/policy_loss", "vf_loss": "losses/value_loss",
             "entropy": "losses/entropy", "approx_kl": "losses/approx_kl",
             "clip_fraction": "losses/clip_fraction", "vf_explained_var": "losses/explained_variance",
             "default_optimizer_learning_rate": "charts/learning_rate"}


def _mean(values) -> float | None:
    return float(np.mean(values)) if len(values) else None


def _max(values) -> float | None:
    return float(np.max(values)) if len(values) else None


def episode_summary(episodes: list[dict], prefix: str = "charts/") -> dict:
    """Means (and the max return) over finished episodes' metric dicts."""
    returns = [e["episode_return_gt"] for e in episodes if "episode_return_gt" in e]
    row = {
        f"{prefix}episodes": len(episodes),
        f"{prefix}gt_return_mean": _mean(returns),
        f"{prefix}gt_return_max": _max(returns),
        f"{prefix}episode_length_mean": _mean([e["episode_length"] for e in episodes if "episode_length" in e]),
        f"{prefix}distance_mean": _mean([e["episode_distance"] for e in episodes if "episode_distance" in e]),
        f"{prefix}total_velocity_mean": _mean([e["episode_total_velocity"] for e in episodes
                                               if "episode_total_velocity" in e]),
        f"{prefix}displacement_mean": _mean([e["episode_displacement"] for e in episodes
                                             if "episode_displacement" in e]),
        f"{prefix}speed_sum_mean": _mean([e["episode_speed_sum"] for e in episodes
                                          if "episode_speed_sum" in e]),
    }
    text = [e["episode_return_text"] for e in episodes if "episode_return_text" in e]
    if text:
        row[f"{prefix}text_return_mean"] = _mean(text)
        row[f"{prefix}text_return_max"] = _max(text)
    return row


def iteration_row(iteration: int, env_steps: int, seconds: float, stats: SampleStats,
                  learner: dict, relabelled: bool) -> dict:
    """The row for one training iteration."""
    row = {"iteration": iteration, "env_steps": env_steps, "time_s": round(seconds, 4)}
    row.update(episode_summary(stats.episodes))
    row["charts/env_steps_per_s"] = stats.steps / seconds if seconds > 0 else None
    row["charts/gt_reward_per_step"] = stats.gt_reward_sum / stats.steps if stats.steps else None
    if relabelled:
        row["charts/text_reward_per_step"] = stats.text_reward_sum / stats.steps if stats.steps else None
        row["charts/reward_frames_per_s"] = (stats.frames_scored / stats.score_seconds
                                             if stats.score_seconds > 0 else None)
        row["charts/reward_calls"] = stats.score_calls
    for key, name in LOSS_KEYS.items():
        if key in learner:
            row[name] = _scalar(learner[key])
    return row


def _scalar(value):
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


class RunLog:
    """Appends rows to metrics.jsonl (flushed every row) and mirrors numbers to TensorBoard."""

    def __init__(self, run_dir: Path, note: str | None = None, tensorboard: bool = True):
        self.path = Path(run_dir) / "metrics.jsonl"
        self.note = note
        self._file = open(self.path, "a")
        self._writer = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            self._writer = SummaryWriter(str(Path(run_dir) / "tb"))
            if note:
                self._writer.add_text("note", note)

    def write(self, row: dict) -> None:
        if self.note:
            row = dict(row, note=self.note)
        self._file.write(json.dumps(row, sort_keys=True) + "\n")
        self._file.flush()
        if self._writer is not None:
            step = int(row.get("env_steps", 0))
            for key, value in row.items():
                if "/" in key and isinstance(value, (int, float)) and value is not None:
                    self._writer.add_scalar(key, value, step)
            self._writer.flush()

    def close(self) -> None:
        self._file.close()
        if self._writer is not None:
            self._writer.close()


def read_rows(run_dir: Path) -> list[dict]:
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def truncate_rows(run_dir: Path, max_env_steps: int) -> int:
    """Drop rows past `max_env_steps` (a resumed run redoes them); returns how many were kept."""
    from tadpol.io import write_text

    rows = [r for r in read_rows(run_dir) if int(r.get("env_steps", 0)) <= max_env_steps]
    write_text(Path(run_dir) / "metrics.jsonl", "".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
    return len(rows)
