"""Text rewards for on-policy (or any) RLlib training: relabel each sample() call's episodes.

At the end of every `EnvRunner.sample()` (the `on_sample_end` callback) the relabeller

1. gathers every step's frame from the episodes' infos (reward i pairs with info i + 1, whose
   frame is o_{t+1}, the state the action led to),
2. scores ALL of the call's frames in ONE `RewardClient.score` request (the shared service, or
   in-process), keyed by (episode id, step) so the source noise is reproducible,
3. replaces the rewards by text reward + shaping (`ShapingSpec.apply`, whose running variance
   carries across the chunks of one episode: state kept per episode id until the episode ends),
4. drops the frames from the infos, so memory holds at most one call's frames,
5. records the ground-truth reward and the episode metrics beside the text return (`stats`).

With no reward spec (`--reward gt`) steps 1-4 are skipped and only 5 runs: the same code path,
no rendering, the env's rewards untouched. A `fixed_score` (tadpol.rewards.kinds.FIXED_SCORES:
0 for `--reward none`, the shaping terms alone; 1 for `--reward constant`, survival alone)
relabels every step with that score plus the shaping terms: nothing scored, nothing rendered.
Evaluation runners (`config.in_evaluation`) never relabel: they report the ground truth.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
import uuid

import numpy as np
from ray.rllib.callbacks.callbacks import RLlibCallback

from tadpol.agents.metrics import SampleStats
from tadpol.rewards.shaping import EpisodeHistory, ShapingSpec
from tadpol.rewards.spec import RewardSpec

EPISODE_METRICS = ("episode_return_gt", "episode_length", "episode_distance",
                   "episode_total_velocity", "episode_displacement", "episode_speed_sum")


def write_rewards(episode, rewards) -> None:
    """Overwrite a chunk's rewards (all of them, in order) through RLlib's `set_rewards`.

    RLlib checks every value against its reward Box space, which makes gymnasium warn
    ("Casting input x to numpy array") once per call for numpy scalars; that warning is muted.
    """
    import warnings

    rewards = np.asarray(rewards, np.float32)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Casting input x to numpy array.*")
        episode.set_rewards(new_data=rewards if episode.is_numpy else list(rewards))


def episode_key(episode_id: str) -> int:
    """RLlib's episode id (a uuid hex string) as the stable int64 the reward noise is keyed by:
    the first 8 bytes of its SHA-256, big-endian, top bit cleared (so it is non-negative).
    The one place this mapping is defined; the same id gives the same key in every process."""
    digest = hashlib.sha256(str(episode_id).encode()).digest()
    return int.from_bytes(digest[:8], "big") & 0x7FFF_FFFF_FFFF_FFFF


class EpisodeIds:
    """Episode ids an env runner hands out: a pure function of (run seed, runner, count).

    RLlib names episodes with random uuids, and the source noise is keyed by the episode id
    (`episode_key`), so with uuids two runs of the same seed score the same frames with
    different noise and cannot reproduce each other. These ids are
    `"{seed}.{worker index}[e].{count}"` ("e" on evaluation runners); the count is part of the
    runner's checkpointed state, so a resumed run goes on with new ids instead of reusing old
    ones. Without a seed the run is not reproducible anyway: uuids, as RLlib does.
    """

    def __init__(self, config, worker_index: int | None):
        self._prefix = None
        if config.seed is not None:
            evaluation = "e" if config.in_evaluation else ""
            self._prefix = f"{int(config.seed)}.{worker_index or 0}{evaluation}"
        self.count = 0

    def next(self) -> str:
        if self._prefix is None:
            return uuid.uuid4().hex
        self.count += 1
        return f"{self._prefix}.{self.count}"


class RewardRelabeler(RLlibCallback):
    """`on_sample_end` relabelling (module docstring). Build it through `relabel_callback()`,
    which binds the spec (a functools.partial: RLlib instantiates callbacks itself, and the
    partial pickles into checkpoints)."""

    def __init__(self, spec: dict | None = None, shaping: dict | None = None,
                 use_service: bool = True, fixed_score: float | None = None):
        super().__init__()
        self.spec = RewardSpec.from_dict(spec) if spec else None
        self.shaping = ShapingSpec(**(shaping or {}))
        if fixed_score is not None and self.spec is not None:
            raise ValueError("a fixed score replaces the reward spec's scores; give one or the other")
        if fixed_score is not None and self.shaping.c1 > 0:
            raise ValueError("the variance of a fixed score is 0: the variance penalty needs a text reward")
        self.fixed_score = None if fixed_score is None else float(fixed_score)
        self.use_service = use_service
        self.client = None
        self.stats = SampleStats()
        self._history: dict[str, EpisodeHistory] = {}
        self._text_return: dict[str, float] = {}

    @property
    def relabels(self) -> bool:
        return self.spec is not None or self.fixed_score is not None

    def _client(self):
        if self.client is None:
            from tadpol.service import RewardClient

            if self.spec.input_kind == "state":
                # A state reward (Text2Reward) is a small sandboxed function, not a model: it runs
                # here, in the env runner, on the states the env put in its infos.
                from tadpol.rewards import build

                self.client = _StateScorer(build(self.spec))
            else:
                self.client = RewardClient(self.spec, use_service=self.use_service)
        return self.client

    def on_sample_end(self, *, env_runner=None, metrics_logger=None, samples=None, **kwargs):
        evaluation = bool(getattr(env_runner.config, "in_evaluation", False)) if env_runner else False
        episodes = [e for e in (samples or []) if len(e) > 0]
        if self.relabels and not evaluation:
            self.relabel(episodes)
        self._record(episodes, relabelled=self.relabels and not evaluation)
        for episode in episodes:
            for info in episode.get_infos():
                info.pop("frame", None)
                info.pop("state", None)
        if metrics_logger is not None and self.spec is not None and not evaluation:
            metrics_logger.log_value(("tadpol", "frames_scored"), sum(len(e) for e in episodes),
                                     reduce="sum")

    def relabel(self, episodes) -> None:
        """Replace the rewards of `episodes` (one sample() call) by shaped text rewards."""
        frames, keys, steps, velocities = [], [], [], []
        # What the reward scores: the rendered frame o_{t+1}, the state (state rewards), or
        # nothing (a fixed score).
        field = None if self.spec is None else "state" if self.spec.input_kind == "state" else "frame"
        for episode in episodes:
            infos = episode.get_infos()
            n = len(episode)
            if len(infos) != n + 1:
                raise RuntimeError(f"episode chunk has {len(infos)} infos for {n} steps; "
                                   "expected one per observation")
            velocities.append([infos[i].get("x_velocity", 0.0) for i in range(1, n + 1)])
            if field is None:
                continue
            missing = [i for i in range(1, n + 1) if field not in infos[i]]
            if missing:
                raise RuntimeError(f"the {self.spec.family} reward needs a {field} in every "
                                   f"step's info; build the env with {field}=True"
                                   .replace("frame=True", "render=True"))
            frames.extend(infos[i][field] for i in range(1, n + 1))
            keys.append(np.full(n, episode_key(episode.id_), np.int64))
            steps.append(episode.t_started + np.arange(n))
        if field is None:
            steps_in_call = sum(len(v) for v in velocities)
            self._write_shaped(episodes, velocities, np.full(steps_in_call, self.fixed_score))
            return
        if not frames:
            return
        start = time.perf_counter()
        batch = np.stack(frames) if field == "frame" else frames
        scores = self._client().score(batch, np.concatenate(keys), np.concatenate(steps))
        self.stats.score_seconds += time.perf_counter() - start
        self.stats.frames_scored += len(frames)
        self.stats.score_calls += 1
        self._write_shaped(episodes, velocities, scores)

    def _write_shaped(self, episodes, velocities, scores) -> None:
        """Each episode's rewards <- shaping(its scores), the running history kept per episode."""
        offset = 0
        seen = set()
        for episode, v in zip(episodes, velocities):
            n = len(episode)
            history = self._history.get(episode.id_, EpisodeHistory())
            shaped, history = self.shaping.apply(scores[offset:offset + n], np.asarray(v), history)
            offset += n
            write_rewards(episode, shaped)
            seen.add(episode.id_)
            if episode.is_done:
                self._history.pop(episode.id_, None)
            else:
                self._history[episode.id_] = history
        # Episodes that no longer appear (cut by a reset) will never continue: forget them.
        for stale in set(self._history) - seen:
            del self._history[stale]

    def _record(self, episodes, relabelled: bool) -> None:
        live = set()
        for episode in episodes:
            infos = episode.get_infos()
            n = len(episode)
            self.stats.steps += n
            self.stats.gt_reward_sum += float(sum(infos[i].get("gt_reward", 0.0)
                                                  for i in range(1, n + 1)))
            text = float(np.sum(episode.get_rewards())) if relabelled else 0.0
            self.stats.text_reward_sum += text
            total = self._text_return.pop(episode.id_, 0.0) + text
            if episode.is_done:
                row = {k: infos[-1][k] for k in EPISODE_METRICS if k in infos[-1]}
                if relabelled:
                    row["episode_return_text"] = total
                self.stats.episodes.append(row)
            else:
                self._text_return[episode.id_] = total
                live.add(episode.id_)
        for stale in set(self._text_return) - live:
            del self._text_return[stale]


class _StateScorer:
    """A state reward model behind the RewardClient interface (`score(items, ids, steps)`)."""

    def __init__(self, model):
        self.model = model

    def score(self, states, episode_ids, steps):
        return self.model.score_states(list(states), episode_ids, steps)


def relabel_callback(spec: RewardSpec | None, shaping: ShapingSpec | None = None,
                     use_service: bool = True, fixed_score: float | None = None):
    """The callbacks_class to give `config.callbacks(...)`: a partial of RewardRelabeler."""
    import functools

    shaping_dict = None
    if shaping is not None:
        shaping_dict = dataclasses.asdict(shaping)
    return functools.partial(RewardRelabeler, spec.to_dict() if spec is not None else None,
                             shaping_dict, use_service, fixed_score)


def relabel_callback_for(settings):
    """The relabeller a run's settings ask for (tadpol.agents.train.RunSettings, any agent): its
    reward spec and shaping terms, or a non-text kind's fixed score (`none`, `constant`) and them."""
    from tadpol.rewards.kinds import FIXED_SCORES

    return relabel_callback(settings.spec, ShapingSpec(**settings.shaping), settings.use_service,
                            fixed_score=FIXED_SCORES.get(settings.reward))


def relabeler_of(env_runner) -> RewardRelabeler | None:
    """The RewardRelabeler among an env runner's callbacks (None if it has none)."""
    for callback in getattr(env_runner, "_callbacks", []):
        if isinstance(callback, RewardRelabeler):
            return callback
    return None
