# Paper appendix B.3: the noise level t_noise; 750 destroys the frame's structure, ~450 works.
name: noise-level
title: "Noise level (appendix B.3): dog, \"a dog walking\", TD-MPC, TADPol at several t_noise"
table: ablation
agent: tdmpc
envs: [dog-run]
# pocket_variant: frame: the paper's TADPol scores one frame; the dog's pocket model is a two-frame
# one, so locally these rows score with the tiny model, as their committed results did.
methods:
  - {label: t=300, reward: tadpol, noise_level: 300, pocket_variant: frame}
  - {label: t=450, reward: tadpol, noise_level: 450, pocket_variant: frame}
  - {label: t=600, reward: tadpol, noise_level: 600, pocket_variant: frame}
  - {label: t=750, reward: tadpol, noise_level: 750, pocket_variant: frame}
prompts:
  dog-run: "a dog walking"
profiles:
  local: {steps: 4000, seeds: [0]}
  paper: {steps: 1000000, seeds: [1, 2, 3]}
