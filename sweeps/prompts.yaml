# Paper section 4.4: prompt sensitivity on Hopper; the best ground-truth return during training.
name: prompts
title: "Prompt sensitivity (section 4.4): Hopper, TADPol, best ground-truth return during training"
table: prompts
agent: rpo
envs: [hopper]
methods:
  - {label: TADPol, reward: tadpol, noise_level: 450, schedule: per-episode}
prompts:
  hopper: ["hopping forward", "jumping up", "try your best"]
profiles:
  paper: {steps: 1000000, seeds: [1, 2, 3]}
