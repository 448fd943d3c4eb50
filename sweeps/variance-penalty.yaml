# Paper appendix A.2: the variance penalty r_t - c1 * exp(-c2 * Var(r_<=t)). With an unaligned
# prompt the agent should learn to end its episodes early while an aligned one keeps them going:
# episode length is the signal. The reward is the paper's TADPol on the committed single-frame
# pocket model (one frame, raw exp(-kappa * mse), per-episode noise), which knows both prompts.
# Aligned: the paper's Hopper prompt (the model's alias of "hopping forward"). Unaligned: "falling
# down", a caption the model knows that a live hopper cannot show (Hopper's health check ends the
# episode before most frames the model calls falling), so staying alive cannot satisfy it.
# The paper gives no values for c1, c2. These come from the measured within-episode spread of this
# reward (benchmarks/variance_spread.py; the constants and the rule that picked them are in
# results/local/variance_spread.md): the variance after the warm-up does not separate the two
# prompts there, so c2 keeps the penalty near c1 all through a fresh policy's episodes and c1 is the
# break-even between the prompts' typical rewards. variance_warmup: the variance of one reward is
# 0, and the first few say nothing yet about whether an episode moves.
# The paper profile runs the same pocket model: the constants are measured on it, not on Stable
# Diffusion (rerun the benchmark on the paper's model before changing that).
name: variance-penalty
title: "Variance penalty (appendix A.2): aligned vs unaligned prompts, Hopper, TADPol (paper) on the single-frame pocket model"
table: ablation
agent: rpo
envs: [hopper]
methods:
  - {label: "TADPol (paper): one frame, raw", reward: tadpol, model: "pocket:frame", noise_level: 450,
     schedule: per-episode}
  - {label: "TADPol (paper): one frame, raw + variance penalty", reward: tadpol, model: "pocket:frame",
     noise_level: 450, schedule: per-episode, c1: 0.5735, c2: 184.7, variance_warmup: 5}
prompts:
  hopper: ["a one-legged stick figure jumping forward over a grid floor", "falling down"]
profiles:
  # local: 4096 env steps (two RPO rollouts) is a smoke run of these constants on two shared
  # cores, not enough to learn the contrast; a longer budget (e.g. 32768) is what the ablation needs.
  local: {steps: 4096, seeds: [0]}
  paper: {steps: 1000000, seeds: [1, 2, 3]}
