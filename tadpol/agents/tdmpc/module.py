"""The TD-MPC RLModule: the world model, and planning as its exploration / inference forward.

Env runners act through `forward_exploration` (plan, then explore: an elite's first action plus
noise) and `forward_inference` (plan, take the mean's first action). The planner's warm start is
the module's recurrent state: STATE_OUT = {"mean": (H, A)} is the final planner mean, which RLlib
keeps per episode and hands back as STATE_IN on the episode's next step (the initial state, zeros,
on a new episode), so every env of every runner has its own warm start and resets with its episode.

Two buffers travel with the weights to the env runners:
  act_randomly   1 during the seed steps (uniform random actions in [-1, 1]), 0 once learning
                 has started (set by the learner)
  agent_steps    the training step count that schedules the planning horizon and the std floor

Actions are in [-1, 1]^A everywhere (model, replay); RLlib's module-to-env connector maps them
onto the env's action box (`normalize_actions`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import InferenceOnlyAPI
from ray.rllib.core.rl_module.torch import TorchRLModule

from tadpol.agents.tdmpc.config import PRESET_FIELDS, TDMPC_V1, TDMPCPreset
from tadpol.agents.tdmpc.planner import PlanResult, linear_schedule, plan, shift_mean
from tadpol.agents.tdmpc.world_model import WorldModel

STATE_MEAN = "mean"


class TDMPCTorchRLModule(TorchRLModule, InferenceOnlyAPI):
    """World model + planner (module docstring). `model_config` holds TDMPCPreset fields."""

    def setup(self):
        if not isinstance(self.action_space, gym.spaces.Box) or len(self.action_space.shape) != 1:
            raise ValueError(f"TD-MPC needs a 1-D Box action space, got {self.action_space}")
        if len(self.observation_space.shape) != 1:
            raise ValueError(f"TD-MPC needs flat observations, got {self.observation_space}")
        cfg = dict(self.model_config or {})
        self.hp = TDMPCPreset.from_dict({k: cfg.get(k, getattr(TDMPC_V1, k)) for k in PRESET_FIELDS})
        self.obs_dim = int(self.observation_space.shape[0])
        self.action_dim = int(self.action_space.shape[0])
        self.world_model = WorldModel(self.obs_dim, self.action_dim, self.hp.latent_dim,
                                      self.hp.mlp_dim, self.hp.enc_dim,
                                      targets=not self.inference_only)
        self.planner = self.hp.planner_settings()
        self.register_buffer("act_randomly", torch.tensor(1.0 if self.hp.seed_steps > 0 else 0.0))
        self.register_buffer("agent_steps", torch.tensor(0, dtype=torch.int64))
        # Planner randomness: one generator per module, seeded from torch's global RNG (which
        # RLlib seeds per worker from config.seed), re-seedable with `seed()`.
        self._seed = int(torch.randint(0, 2**62, (1,)).item())
        self._generator: torch.Generator | None = None

    # --- InferenceOnlyAPI ------------------------------------------------------------------------

    def get_non_inference_attributes(self) -> list[str]:
        return ["world_model.target_encoder", "world_model.target_q1", "world_model.target_q2"]

    # --- state: the planner's warm start --------------------------------------------------------

    def get_initial_state(self) -> dict:
        return {STATE_MEAN: torch.zeros(self.hp.horizon, self.action_dim)}

    # --- randomness -----------------------------------------------------------------------------

    def seed(self, seed: int) -> None:
        """Re-seed the planner's generator (equal seeds, weights and inputs: equal actions)."""
        self._seed = int(seed)
        self._generator = None

    @property
    def device(self) -> torch.device:
        return self.act_randomly.device

    def generator(self) -> torch.Generator:
        if self._generator is None or self._generator.device != self.device:
            self._generator = torch.Generator(device=self.device)
            self._generator.manual_seed(self._seed)
        return self._generator

    # --- schedules ------------------------------------------------------------------------------

    def planning_horizon(self) -> int:
        step = int(self.agent_steps)
        if self.hp.horizon_warmup <= 0:
            return self.hp.horizon
        return int(min(self.hp.horizon, linear_schedule(1, self.hp.horizon, self.hp.horizon_warmup, step)))

    def std_floor(self) -> float:
        return linear_schedule(self.hp.std_start, self.hp.std_end, self.hp.std_steps,
                               int(self.agent_steps))

    # --- acting ---------------------------------------------------------------------------------

    @torch.no_grad()
    def plan(self, obs: torch.Tensor, prev_mean: torch.Tensor | None = None,
             explore: bool = False) -> PlanResult:
        """Plan from raw observations (B, D); `prev_mean` (B, H, A) is the last step's mean."""
        obs = obs.to(self.device, torch.float32)
        z = self.world_model.encode(obs)
        init = None if prev_mean is None else shift_mean(prev_mean.to(self.device, torch.float32))
        result = plan(self.world_model, z, self.planner, horizon=self.planning_horizon(),
                      init_mean=init, std_floor=self.std_floor(), explore=explore,
                      generator=self.generator())
        h = result.mean.shape[1]
        if h < self.hp.horizon:  # horizon warm-up: keep the state's shape
            pad = torch.zeros(result.mean.shape[0], self.hp.horizon - h, self.action_dim,
                              device=result.mean.device)
            result.mean = torch.cat([result.mean, pad], dim=1)
        return result

    @torch.no_grad()
    def act(self, obs: np.ndarray, state: np.ndarray | None = None,
            explore: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """numpy in, numpy out, outside RLlib (evaluation, videos, benchmarks):
        obs (B, D), state (B, H, A) or None -> actions (B, A) in [-1, 1], the next state."""
        prev = None if state is None else torch.as_tensor(state)
        result = self.plan(torch.as_tensor(np.asarray(obs, np.float32)), prev, explore)
        return result.action.cpu().numpy(), result.mean.cpu().numpy()

    def policy_action(self, obs: torch.Tensor) -> torch.Tensor:
        """The policy prior's noise-free action pi(encode(obs)) (deterministic)."""
        with torch.no_grad():
            return self.world_model.pi(self.world_model.encode(obs.to(self.device, torch.float32)))

    def _act_batch(self, batch: dict[str, Any], explore: bool) -> dict[str, Any]:
        obs = batch[Columns.OBS]
        time_rank = obs.dim() == 3  # RLlib adds a time axis for stateful modules
        if time_rank:
            obs = obs[:, 0]
        state = batch.get(Columns.STATE_IN)
        prev = state[STATE_MEAN] if state is not None else None
        if explore and bool(self.act_randomly > 0.5):
            b = obs.shape[0]
            g = self.generator()
            actions = torch.rand((b, self.action_dim), generator=g, device=self.device) * 2 - 1
            mean = torch.zeros(b, self.hp.horizon, self.action_dim, device=self.device)
        else:
            result = self.plan(obs, prev, explore)
            actions, mean = result.action, result.mean
        if time_rank:
            actions = actions[:, None]
        return {Columns.ACTIONS: actions, Columns.STATE_OUT: {STATE_MEAN: mean}}

    def _forward_inference(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return self._act_batch(batch, explore=False)

    def _forward_exploration(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return self._act_batch(batch, explore=True)

    # --- training -------------------------------------------------------------------------------

    def _forward_train(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        """Roll the model along the replayed sequences: obs (B, H+1, D), actions (B, H, A) ->
        latents z_0..z_H (z_0 encoded, the rest predicted), Q1/Q2 and reward predictions."""
        wm = self.world_model
        obs, actions = batch[Columns.OBS], batch[Columns.ACTIONS]
        z = wm.encode(obs[:, 0])
        zs, q1s, q2s, rs = [z], [], [], []
        for t in range(actions.shape[1]):
            a = actions[:, t]
            q1, q2 = wm.Q(z, a)
            rs.append(wm.reward(z, a))
            z = wm.next(z, a)
            zs.append(z)
            q1s.append(q1)
            q2s.append(q2)
        return {"z": torch.stack(zs, 1), "q1": torch.stack(q1s, 1), "q2": torch.stack(q2s, 1),
                "reward": torch.stack(rs, 1)}
