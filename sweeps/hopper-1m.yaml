# The agent's long reference run: RPO (CleanRL's hyperparameters, alpha 0.5) on Hopper with the
# env's own reward for the paper's 1M steps, beside CleanRL's published PPO result and CleanRL's
# RPO run beside it on the same machine. It checks the agent, not TADPol: no text reward here, so the
# local profile runs the paper's budget (16 minutes for both seeds on 2 cores).
name: hopper-1m
title: "Hopper, ground-truth reward, 1M steps: our RPO beside CleanRL's"
table: reference
agent: rpo
envs: [hopper]
methods:
  - {label: Environment Reward, reward: gt}
profiles:
  # Evaluating every 2048-step iteration (the local default) would cost more than training here.
  local: {steps: 1000000, seeds: [1, 2], eval_every: 25, eval_episodes: 5}
  paper: {steps: 1000000, seeds: [1, 2, 3]}
