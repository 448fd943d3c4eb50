# Paper appendix B.3: the noise level t_noise; 750 destroys the frame's structure, ~450 works.
name: noise-level
title: "Noise level (appendix B.3): dog, \"a dog walking\", TD-MPC, TADPol at several t_noise"
table: ablation
agent: tdmpc
envs: [dog-run]
methods:
  - {label: t=300, reward: tadpol, noise_level: 300}
  - {label: t=450, reward: tadpol, noise_level: 450}
  - {label: t=600, reward: tadpol, noise_level: 600}
  - {label: t=750, reward: tadpol, noise_level: 750}
prompts:
  dog-run: "a dog walking"
profiles:
  local: {steps: 4000, seeds: [0]}
  paper: {steps: 1000000, seeds: [1, 2, 3]}
