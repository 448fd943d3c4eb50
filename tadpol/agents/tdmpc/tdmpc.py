"""TD-MPC as an RLlib Algorithm (new API stack): sample with the planner, replay, update, sync.

One `training_step()`:

1. every env runner samples `rollout_steps` agent steps per env with the module's exploration
   forward (planning; uniform random actions while the module's `act_randomly` is set, i.e.
   during the seed steps). Callbacks (the text-reward relabeller's `on_sample_end`) have
   rewritten the rewards before the episodes leave the runner;
2. the episode chunks go into the sequence replay (tadpol.agents.tdmpc.replay);
3. once `seed_steps` agent steps are in, the learner takes `updates_per_step` gradient steps per
   agent step sampled (the first time: `pretrain_updates`, TD-MPC v1's seed_steps updates), in
   learner calls of up to `max_update_rows` replayed sequences each, `batch_size` per step;
4. the learner's module weights (inference part: no target nets; with the act_randomly and
   agent_steps buffers) are synced to every env runner, local and remote.

Agent steps count env-runner steps (an action repeat of k makes them k control steps each).
Checkpoints (`save_to_path` / `restore_from_path` / `from_checkpoint`) hold the learner (weights,
both Adam states), the counters, and the replay only with `store_buffer_in_checkpoints=True`;
restored without it, updates wait until the replay again holds a batch.
"""

from __future__ import annotations

import math

import numpy as np
import tree
from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch
from ray.rllib.utils.metrics import (
    ENV_RUNNER_RESULTS,
    ENV_RUNNER_SAMPLING_TIMER,
    LEARNER_RESULTS,
    LEARNER_UPDATE_TIMER,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    SYNCH_WORKER_WEIGHTS_TIMER,
    TIMERS,
)

from tadpol.agents.tdmpc.config import TDMPCConfig
from tadpol.agents.tdmpc.replay import SequenceReplay

TDMPC_STATE = "tdmpc"


class TDMPC(Algorithm):
    """See the module docstring."""

    @classmethod
    def get_default_config(cls) -> TDMPCConfig:
        return TDMPCConfig()

    def setup(self, config) -> None:
        super().setup(config)
        self.hp = self.config.preset()
        obs_space, act_space = self._single_spaces()
        self.replay = SequenceReplay(self.hp.buffer_capacity, int(np.prod(obs_space.shape)),
                                     int(np.prod(act_space.shape)), self.hp.horizon,
                                     seed=self.config.seed)
        self.agent_steps = 0
        self.gradient_steps = 0
        self.learning_started = False
        self._update_credit = 0.0
        self.last_timings: dict = {}

    def _single_spaces(self):
        from ray.rllib.env import INPUT_ENV_SINGLE_SPACES

        spaces = self.spaces or self.env_runner_group.get_spaces()
        if INPUT_ENV_SINGLE_SPACES in spaces:
            return spaces[INPUT_ENV_SINGLE_SPACES]
        return spaces[DEFAULT_MODULE_ID]

    @property
    def env_steps(self) -> int:
        """Control steps: agent steps times the action repeat (for the dog; 1 elsewhere)."""
        repeat = int(dict(self.config.env_config or {}).get("action_repeat", 1))
        return self.agent_steps * repeat

    # --- one iteration ----------------------------------------------------------------------------

    def training_step(self) -> None:
        import time

        hp = self.hp
        runners = self.env_runner_group
        n_remote = runners.num_remote_workers()
        per_runner = hp.rollout_steps * hp.num_envs
        if self.agent_steps < hp.seed_steps:  # end the random phase exactly at seed_steps
            left = hp.seed_steps - self.agent_steps
            per_runner = max(1, min(per_runner, math.ceil(left / max(1, n_remote))))
        explore = bool(self.config.explore)

        start = time.perf_counter()
        with self.metrics.log_time((TIMERS, ENV_RUNNER_SAMPLING_TIMER)):
            sampled = runners.foreach_env_runner(
                lambda runner: (runner.sample(num_timesteps=per_runner, explore=explore),
                                runner.get_metrics()),
                local_env_runner=n_remote == 0)
        episodes = tree.flatten([s[0] for s in sampled])
        self.metrics.aggregate([s[1] for s in sampled], key=ENV_RUNNER_RESULTS)
        added = self.replay.add_episodes(episodes)
        self.agent_steps += added
        sample_s = time.perf_counter() - start

        updates = 0
        start = time.perf_counter()
        if self.agent_steps >= hp.seed_steps and self.replay.num_starts > 0:
            if not self.learning_started:
                updates = hp.first_updates
                self.learning_started = True
            else:
                self._update_credit += added * hp.updates_per_step
                updates = int(self._update_credit)
                self._update_credit -= updates
            updates = max(updates, 1) if self.gradient_steps == 0 else updates
            with self.metrics.log_time((TIMERS, LEARNER_UPDATE_TIMER)):
                self._update(updates)
            with self.metrics.log_time((TIMERS, SYNCH_WORKER_WEIGHTS_TIMER)):
                runners.sync_weights(from_worker_or_learner_group=self.learner_group,
                                     inference_only=True)
        update_s = time.perf_counter() - start
        self.last_timings = {"agent_steps": added, "sample_s": sample_s, "updates": updates,
                             "update_s": update_s}
        self.metrics.log_dict({"agent_steps": self.agent_steps, "env_steps": self.env_steps,
                               "gradient_steps": self.gradient_steps,
                               "replay_size": len(self.replay)}, key=TDMPC_STATE, window=1)

    def _update(self, num_updates: int) -> None:
        hp = self.hp
        per_call = max(1, hp.max_update_rows // hp.batch_size)
        lifetime = self.metrics.peek((ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME), default=0)
        remaining = int(num_updates)
        while remaining > 0:
            k = min(remaining, per_call)
            sample = self.replay.sample(k * hp.batch_size)
            batch = MultiAgentBatch({DEFAULT_MODULE_ID: SampleBatch(sample)},
                                    env_steps=k * hp.batch_size)
            results = self.learner_group.update(
                batch=batch, minibatch_size=hp.batch_size, num_epochs=1,
                shuffle_batch_per_epoch=False,
                timesteps={NUM_ENV_STEPS_SAMPLED_LIFETIME: lifetime,
                           "tdmpc_agent_steps": self.agent_steps})
            self.metrics.aggregate(results, key=LEARNER_RESULTS)
            self.gradient_steps += k
            remaining -= k

    # --- the modules, for acting outside RLlib's env runners -------------------------------------

    def inference_module(self):
        """The module the driver can plan with: the local env runner's (synced), or else the
        learner's."""
        runner = self.env_runner
        if runner is not None and getattr(runner, "module", None) is not None:
            return runner.module
        return self.learner_group._learner.module[DEFAULT_MODULE_ID].unwrapped()

    def learner_module(self):
        """The local learner's module (num_learners=0), or a copy with the learner's weights."""
        learner = getattr(self.learner_group, "_learner", None)
        if learner is not None:
            return learner.module[DEFAULT_MODULE_ID].unwrapped()
        module = self.config.get_rl_module_spec(spaces=self.spaces).build()
        module.set_state(self.learner_group.get_state(
            components="learner/rl_module/" + DEFAULT_MODULE_ID)["learner"]["rl_module"][DEFAULT_MODULE_ID])
        return module

    # --- relabeller statistics from every runner -------------------------------------------------

    def drain_sample_stats(self):
        """The relabellers' SampleStats since the last call, merged over the env runners that
        sample (None when there is no relabeller)."""
        from tadpol.agents.metrics import SampleStats
        from tadpol.agents.relabel import relabeler_of

        def drain(runner):
            relabeler = relabeler_of(runner)
            return relabeler.stats.drain() if relabeler is not None else None

        runners = self.env_runner_group
        parts = [p for p in runners.foreach_env_runner(
            drain, local_env_runner=runners.num_remote_workers() == 0) if p is not None]
        if not parts:
            return None
        out = SampleStats()
        for p in parts:
            out.steps += p.steps
            out.gt_reward_sum += p.gt_reward_sum
            out.text_reward_sum += p.text_reward_sum
            out.frames_scored += p.frames_scored
            out.score_seconds = max(out.score_seconds, p.score_seconds)
            out.score_calls += p.score_calls
            out.episodes.extend(p.episodes)
        return out

    # --- checkpoints ----------------------------------------------------------------------------

    def get_state(self, components=None, *, not_components=None, **kwargs):
        state = super().get_state(components, not_components=not_components, **kwargs)
        own = {"agent_steps": self.agent_steps, "gradient_steps": self.gradient_steps,
               "learning_started": self.learning_started, "update_credit": self._update_credit}
        if self.config.store_buffer_in_checkpoints:
            own["replay"] = self.replay.get_state()
        state[TDMPC_STATE] = own
        return state

    def set_state(self, state) -> None:
        super().set_state(state)
        own = state.get(TDMPC_STATE)
        if own:
            self.agent_steps = int(own["agent_steps"])
            self.gradient_steps = int(own["gradient_steps"])
            self.learning_started = bool(own["learning_started"])
            self._update_credit = float(own.get("update_credit", 0.0))
            if "replay" in own:
                self.replay.set_state(own["replay"])
