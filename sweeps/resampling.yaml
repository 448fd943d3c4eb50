# Paper appendix B.3: how often the source noise is redrawn: per frame, per episode, once.
name: resampling
title: "Source-noise resampling (appendix B.3): dog, \"a dog walking\", TD-MPC, TADPol"
table: ablation
agent: tdmpc
envs: [dog-run]
# pocket_variant: frame: the paper's TADPol scores one frame; the dog's pocket model is a two-frame
# one, so locally these rows score with the tiny model, as their committed results did.
methods:
  - {label: per-frame, reward: tadpol, schedule: per-frame, pocket_variant: frame}
  - {label: per-episode, reward: tadpol, schedule: per-episode, pocket_variant: frame}
  - {label: global, reward: tadpol, schedule: global, pocket_variant: frame}
prompts:
  dog-run: "a dog walking"
profiles:
  local: {steps: 4000, seeds: [0]}
  paper: {steps: 1000000, seeds: [1, 2, 3]}
