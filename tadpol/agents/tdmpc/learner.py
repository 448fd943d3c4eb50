"""TD-MPC's losses on RLlib's TorchLearner.

A train batch holds B replayed sequences of H steps: obs (B, H+1, D), actions (B, H, A),
rewards (B, H), terminateds (B, H). The module rolls its latent model along each sequence
(`_forward_train`: z_0 = encode(s_0), z_{t+1} = next(z_t, a_t)); then, with weights rho^t:

    consistency  sum_t rho^t mean_l (z_{t+1} - target_encode(s_{t+1}))^2
    reward       sum_t rho^t (reward(z_t, a_t) - r_t)^2
    value        sum_t rho^t sum_i (Q_i(z_t, a_t) - y_t)^2
                 y_t = r_t + gamma (1 - done_t) min_i target_Q_i(z', pi(z', min_std)),
                 z' = encode(s_{t+1}) (online encoder, no gradient)
    model loss   (2 * consistency + 0.5 * reward + 0.1 * value) / H, averaged over the batch
    policy loss  sum_t rho^t -min_i Q_i(sg(z_t), pi(sg(z_t), min_std)), t = 0..H, with the Q
                 weights held fixed (gradients reach the policy only)

Two Adam optimisers (model: encoder, dynamics, reward, Q; policy: pi), each with its own
gradient-norm clip; after every `target_update_every` gradient steps the target encoder and
target Qs move by EMA (tau). Differences from TD-MPC v1: uniform replay (v1: prioritised), and the
policy loss uses the Q weights from before this step's model update (v1 steps the model first);
the losses are otherwise v1's.
"""

from __future__ import annotations

import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.torch.torch_learner import TorchLearner
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch

from tadpol.agents.tdmpc.module import TDMPCTorchRLModule

LOSS_NAMES = ("consistency_loss", "reward_loss", "value_loss", "policy_loss", "model_loss")


def rho_weights(horizon: int, rho: float, device=None) -> torch.Tensor:
    return rho ** torch.arange(horizon, dtype=torch.float32, device=device)


def tdmpc_losses(module: TDMPCTorchRLModule, batch: dict, fwd_out: dict) -> dict:
    """The loss terms (module docstring) as a dict of scalars; `total` is what to minimise."""
    hp = module.hp
    wm = module.world_model
    obs, actions = batch[Columns.OBS], batch[Columns.ACTIONS]
    rewards = batch[Columns.REWARDS].float()
    done = batch[Columns.TERMINATEDS].float()
    H = actions.shape[1]
    w = rho_weights(H, hp.rho, obs.device)

    with torch.no_grad():
        next_obs = obs[:, 1:]
        target_z = wm.target_encode(next_obs)                              # (B, H, L)
        z_next = wm.encode(next_obs)
        tq1, tq2 = wm.target_Q(z_next, wm.pi(z_next, hp.min_std, module.generator()))
        td_target = rewards + hp.discount * (1.0 - done) * torch.min(tq1, tq2)

    z_pred = fwd_out["z"]                                                   # (B, H+1, L)
    consistency = ((z_pred[:, 1:] - target_z) ** 2).mean(-1)               # (B, H)
    reward = (fwd_out["reward"] - rewards) ** 2
    value = (fwd_out["q1"] - td_target) ** 2 + (fwd_out["q2"] - td_target) ** 2
    consistency_loss = (consistency * w).sum(1).mean()
    reward_loss = (reward * w).sum(1).mean()
    value_loss = (value * w).sum(1).mean()
    model_loss = (hp.consistency_coef * consistency_loss + hp.reward_coef * reward_loss
                  + hp.value_coef * value_loss) / H

    zs = z_pred.detach()                                                    # (B, H+1, L)
    a = wm.pi(zs, hp.min_std, module.generator())
    q1, q2 = wm.Q_frozen(zs, a)
    w_pi = rho_weights(H + 1, hp.rho, obs.device)
    policy_loss = (-torch.min(q1, q2).mean(0) * w_pi).sum()
    return {"consistency_loss": consistency_loss, "reward_loss": reward_loss,
            "value_loss": value_loss, "model_loss": model_loss, "policy_loss": policy_loss,
            "total": model_loss + policy_loss,
            "td_target_mean": td_target.mean(), "q_mean": fwd_out["q1"].mean()}


class TDMPCTorchLearner(TorchLearner):
    """TD-MPC on RLlib's TorchLearner (module docstring)."""

    def build(self) -> None:
        threads = int(getattr(self.config, "torch_threads", 0) or 0)
        if threads > 0 and self.config.num_learners == 0:
            torch.set_num_threads(threads)
        super().build()
        self._gradient_steps = 0

    def _create_iterator_if_necessary(self, *, training_data, minibatch_size=None, **kwargs):
        """Gradient steps over consecutive `minibatch_size` slices of one call's sequences.

        The batch is converted to tensors once; each slice is a view (RLlib's cyclic iterator
        would need SEQ_LENS for a stateful module and copies every minibatch). Each call's
        rows are fresh replay samples, so one pass (no epochs, no shuffling) is what TD-MPC does.
        """
        batch = self._make_batch_if_necessary(training_data=training_data)
        sizes = {len(b) for b in batch.policy_batches.values()}
        total = max(sizes) if sizes else 0
        size = int(minibatch_size or total)

        def slices():
            for start in range(0, total - size + 1, size):
                yield MultiAgentBatch(
                    {mid: SampleBatch({k: v[start:start + size] for k, v in b.items()})
                     for mid, b in batch.policy_batches.items()}, env_steps=size)

        return slices()

    def configure_optimizers_for_module(self, module_id, config=None) -> None:
        module = self._module[module_id]
        wm = module.world_model
        for name, params in (("model", wm.model_parameters()), ("pi", wm.policy_parameters())):
            self.register_optimizer(module_id=module_id, optimizer_name=name,
                                    optimizer=torch.optim.Adam(params), params=params,
                                    lr_or_lr_schedule=config.lr)

    def compute_loss_for_module(self, *, module_id, config, batch, fwd_out):
        module = self._module[module_id].unwrapped()
        terms = tdmpc_losses(module, batch, fwd_out)
        self.metrics.log_dict({k: v.detach() for k, v in terms.items() if k != "total"},
                              key=module_id, window=1)
        return terms["total"]

    def apply_gradients(self, gradients_dict) -> None:
        super().apply_gradients(gradients_dict)
        self._gradient_steps += 1
        every = int(getattr(self.config, "target_update_every", 1))
        if self._gradient_steps % every == 0:
            tau = float(getattr(self.config, "tau", 0.01))
            for module_id in self.module.keys():
                self.module[module_id].unwrapped().world_model.update_targets(tau)

    def after_gradient_based_update(self, *, timesteps) -> None:
        """Learning has started: stop acting randomly; hand the step count to the schedules."""
        super().after_gradient_based_update(timesteps=timesteps)
        steps = timesteps.get("tdmpc_agent_steps")
        for module_id in self.module.keys():
            module = self.module[module_id].unwrapped()
            module.act_randomly.fill_(0.0)
            if steps is not None:
                module.agent_steps.fill_(int(steps))

    def get_state(self, *args, **kwargs):
        state = super().get_state(*args, **kwargs)
        state["tdmpc_gradient_steps"] = self._gradient_steps
        return state

    def set_state(self, state) -> None:
        super().set_state(state)
        self._gradient_steps = int(state.get("tdmpc_gradient_steps", self._gradient_steps))
