# Paper appendix B.3: how often the source noise is redrawn: per frame, per episode, once.
name: resampling
title: "Source-noise resampling (appendix B.3): dog, \"a dog walking\", TD-MPC, TADPol"
table: ablation
agent: tdmpc
envs: [dog-run]
methods:
  - {label: per-frame, reward: tadpol, schedule: per-frame}
  - {label: per-episode, reward: tadpol, schedule: per-episode}
  - {label: global, reward: tadpol, schedule: global}
prompts:
  dog-run: "a dog walking"
profiles:
  local: {steps: 4000, seeds: [0]}
  paper: {steps: 1000000, seeds: [1, 2, 3]}
