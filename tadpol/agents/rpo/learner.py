"""CleanRL's PPO update on RLlib's Learner: advantages, the clipped losses, and a lean update loop.

Differences from RLlib's PPO learner as shipped, each one of CleanRL's choices:

- advantages are normalised per minibatch (not once per train batch), value targets keep the
  old value predictions so the value loss can be clipped around them:
      L_V = 0.5 * max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2)
  (RLlib clips the squared error at `vf_clip_param` instead);
- Adam with eps 1e-5, one global gradient-norm clip over actor and critic together;
- the update loop: RLlib's iterator slices a MultiAgentBatch per minibatch and logs a dozen
  metrics per gradient step; here the batch is converted once, padded rows (RLlib's artificial
  bootstrap steps) are dropped, minibatches are index tensors into it, and metrics are logged
  once per `update()` call. That is most of the speed difference (see benchmarks/train_speed.py).

GAE itself is RLlib's (`compute_value_targets`): it bootstraps truncated episodes with V of the
last observation, where CleanRL treats a time-limit truncation as a termination.
"""

from __future__ import annotations

import numpy as np
import torch
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.learner import ENTROPY_KEY, POLICY_LOSS_KEY, VF_LOSS_KEY
from ray.rllib.core.learner.training_data import TrainingData
from ray.rllib.evaluation.postprocessing import Postprocessing
from ray.rllib.utils.numpy import convert_to_numpy
from ray.rllib.utils.postprocessing.value_predictions import compute_value_targets

ADVANTAGES = Postprocessing.ADVANTAGES
VALUE_TARGETS = Postprocessing.VALUE_TARGETS
OLD_VALUES = Columns.VF_PREDS


class ValueTargetsAndAdvantages(ConnectorV2):
    """Learner connector piece: V_old, GAE(gamma, lambda) targets and raw advantages.

    Runs last in the learner pipeline, on the batch RLlib built from the episodes (already
    extended by one artificial step per episode chunk for the bootstrap value).
    """

    def __init__(self, input_observation_space=None, input_action_space=None, *, gamma, lambda_):
        super().__init__(input_observation_space, input_action_space)
        self.gamma = gamma
        self.lambda_ = lambda_

    def __call__(self, *, rl_module, episodes, batch, **kwargs):
        for module_id, module_batch in batch.items():
            module = rl_module[module_id]
            with torch.no_grad():
                values = module.compute_values(module_batch)
            values_np = convert_to_numpy(values)
            targets = compute_value_targets(
                values=values_np,
                rewards=convert_to_numpy(module_batch[Columns.REWARDS]),
                terminateds=convert_to_numpy(module_batch[Columns.TERMINATEDS]),
                truncateds=convert_to_numpy(module_batch[Columns.TRUNCATEDS]),
                gamma=self.gamma,
                lambda_=self.lambda_,
            )
            device = values.device
            module_batch[OLD_VALUES] = values.detach()
            module_batch[VALUE_TARGETS] = torch.as_tensor(targets, dtype=torch.float32, device=device)
            module_batch[ADVANTAGES] = module_batch[VALUE_TARGETS] - module_batch[OLD_VALUES]
        return batch


def clipped_losses(new_logp, old_logp, advantages, new_values, old_values, returns, clip: float,
                   clip_value: bool = True) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """CleanRL's policy and value losses for one minibatch (advantages normalised here).

    Returns (policy_loss, value_loss, stats) with value_loss already halved.
    """
    log_ratio = new_logp - old_logp
    ratio = log_ratio.exp()
    adv = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    policy_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1.0 - clip, 1.0 + clip)).mean()
    unclipped = (new_values - returns) ** 2
    if clip_value:
        v_clipped = old_values + (new_values - old_values).clamp(-clip, clip)
        value_loss = 0.5 * torch.max(unclipped, (v_clipped - returns) ** 2).mean()
    else:
        value_loss = 0.5 * unclipped.mean()
    with torch.no_grad():
        stats = {
            "approx_kl": ((ratio - 1.0) - log_ratio).mean(),
            "clip_fraction": ((ratio - 1.0).abs() > clip).float().mean(),
        }
    return policy_loss, value_loss, stats


class RPOTorchLearner(PPOTorchLearner):
    """PPOTorchLearner with CleanRL's advantages, losses, optimiser and a lean update loop.

    Reads from `config.learner_config_dict`: adam_eps (1e-5), clip_value_loss (True),
    torch_threads (set torch's intra-op threads for this process when given),
    keep_last_batch (False: when True, `last_batch` holds the numpy columns of the latest train
    batch, artificial steps removed; the tests read the rewards the learner saw there).
    """

    def build(self) -> None:
        extra = self.config.learner_config_dict
        if extra.get("torch_threads"):
            torch.set_num_threads(int(extra["torch_threads"]))
        super().build()
        self._adam_eps = float(extra.get("adam_eps", 1e-5))
        self._clip_value_loss = bool(extra.get("clip_value_loss", True))
        self._keep_last_batch = bool(extra.get("keep_last_batch", False))
        self.last_batch: dict | None = None
        if self._learner_connector is not None:
            # Replace RLlib's GAE piece (batch-normalised advantages, no V_old) by ours.
            self._learner_connector.remove("GeneralAdvantageEstimation")
            self._learner_connector.append(
                ValueTargetsAndAdvantages(gamma=self.config.gamma, lambda_=self.config.lambda_))

    def configure_optimizers_for_module(self, module_id, config=None) -> None:
        module = self._module[module_id]
        params = self.get_parameters(module)
        eps = float(self.config.learner_config_dict.get("adam_eps", 1e-5))
        self.register_optimizer(module_id=module_id, optimizer=torch.optim.Adam(params, eps=eps),
                                params=params, lr_or_lr_schedule=config.lr)

    def compute_loss_for_module(self, *, module_id, config, batch, fwd_out):
        """The loss RLlib's own `_update` path would use (kept for API completeness)."""
        module = self.module[module_id].unwrapped()
        dist = module.get_train_action_dist_cls().from_logits(fwd_out[Columns.ACTION_DIST_INPUTS])
        policy_loss, value_loss, _ = clipped_losses(
            dist.logp(batch[Columns.ACTIONS]), batch[Columns.ACTION_LOGP], batch[ADVANTAGES],
            module.compute_values(batch), batch[OLD_VALUES], batch[VALUE_TARGETS],
            config.clip_param, self._clip_value_loss)
        entropy = dist.entropy().mean()
        return policy_loss + config.vf_loss_coeff * value_loss - config.entropy_coeff * entropy

    # --- the update loop ------------------------------------------------------------------------

    def update(self, batch=None, batches=None, batch_refs=None, episodes=None, episodes_refs=None,
               data_iterators=None, training_data=None, *, timesteps=None, num_total_minibatches=0,
               num_epochs: int = 1, minibatch_size: int | None = None,
               shuffle_batch_per_epoch: bool = False, _no_metrics_reduce: bool = False, **kwargs):
        self._check_is_built()
        timesteps = timesteps or {}
        self.before_gradient_based_update(timesteps=timesteps)
        if training_data is None:
            training_data = TrainingData(batch=batch, batches=batches, batch_refs=batch_refs,
                                         episodes=episodes, episodes_refs=episodes_refs,
                                         data_iterators=data_iterators)
        training_data.validate()
        training_data.solve_refs()
        self._weights_seq_no += 1
        multi_batch = self._make_batch_if_necessary(training_data=training_data)
        for module_id, module_batch in multi_batch.policy_batches.items():
            if not self.should_module_be_updated(module_id, multi_batch):
                continue
            self._update_module(module_id, module_batch, num_epochs,
                                minibatch_size or len(module_batch), shuffle_batch_per_epoch)
        self._log_steps_trained_metrics(multi_batch)
        self.after_gradient_based_update(timesteps=timesteps)
        if not _no_metrics_reduce:
            return self.metrics.reduce()

    def _update_module(self, module_id, module_batch, num_epochs: int, minibatch_size: int,
                       shuffle: bool) -> None:
        config = self.config.get_config_for_module(module_id)
        module = self.module[module_id].unwrapped()
        columns = (Columns.OBS, Columns.ACTIONS, Columns.ACTION_LOGP, ADVANTAGES, VALUE_TARGETS,
                   OLD_VALUES)
        data = {k: torch.as_tensor(module_batch[k], device=self._device) for k in columns}
        if Columns.LOSS_MASK in module_batch:
            keep = torch.as_tensor(module_batch[Columns.LOSS_MASK], device=self._device).bool()
            data = {k: v[keep] for k, v in data.items()}
        else:
            keep = None
        if self._keep_last_batch:
            rewards = convert_to_numpy(module_batch[Columns.REWARDS])
            mask = convert_to_numpy(keep) if keep is not None else slice(None)
            self.last_batch = {k: convert_to_numpy(v) for k, v in data.items()}
            self.last_batch[Columns.REWARDS] = np.asarray(rewards)[mask]
        n = len(data[Columns.OBS])
        optimizer = self.get_optimizer(module_id)
        params = [p for group in optimizer.param_groups for p in group["params"]]
        dist_cls = module.get_train_action_dist_cls()
        grad_clip = config.grad_clip
        clip, vf_coef, ent_coef = config.clip_param, config.vf_loss_coeff, config.entropy_coeff
        sums = {"policy": 0.0, "value": 0.0, "entropy": 0.0, "approx_kl": 0.0, "clip_fraction": 0.0}
        steps = 0
        module.train()
        for _ in range(num_epochs):
            order = torch.randperm(n, device=self._device) if shuffle else torch.arange(n)
            for start in range(0, n, minibatch_size):
                idx = order[start:start + minibatch_size]
                mb = {k: v[idx] for k, v in data.items()}
                out = module.forward_train({Columns.OBS: mb[Columns.OBS]})
                dist = dist_cls.from_logits(out[Columns.ACTION_DIST_INPUTS])
                new_values = module.compute_values(mb)
                policy_loss, value_loss, stats = clipped_losses(
                    dist.logp(mb[Columns.ACTIONS]), mb[Columns.ACTION_LOGP], mb[ADVANTAGES],
                    new_values, mb[OLD_VALUES], mb[VALUE_TARGETS], clip, self._clip_value_loss)
                entropy = dist.entropy().mean()
                loss = policy_loss + vf_coef * value_loss - ent_coef * entropy
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if grad_clip:
                    torch.nn.utils.clip_grad_norm_(params, grad_clip)
                optimizer.step()
                steps += 1
                for key, value in (("policy", policy_loss), ("value", value_loss),
                                   ("entropy", entropy), ("approx_kl", stats["approx_kl"]),
                                   ("clip_fraction", stats["clip_fraction"])):
                    sums[key] += float(value.detach())
        steps = max(steps, 1)
        with torch.no_grad():
            values = module.compute_values(data)
            returns = data[VALUE_TARGETS]
            explained = 1.0 - float(torch.var(returns - values) / (torch.var(returns) + 1e-8))
        self.metrics.log_dict({
            POLICY_LOSS_KEY: sums["policy"] / steps,
            VF_LOSS_KEY: sums["value"] / steps,
            ENTROPY_KEY: sums["entropy"] / steps,
            "approx_kl": sums["approx_kl"] / steps,
            "clip_fraction": sums["clip_fraction"] / steps,
            "vf_explained_var": explained,
            "gradient_steps": steps,
            self.TOTAL_LOSS_KEY: float(loss.detach()) if steps else 0.0,
        }, key=module_id, window=1)
