# Paper section 4.4: prompt sensitivity on Hopper; the best ground-truth return during training.
name: prompts
title: "Prompt sensitivity (section 4.4): Hopper, TADPol, best ground-truth return during training"
table: prompts
agent: rpo
envs: [hopper]
# The paper's version: Hopper-v3 needs mujoco-py, which no longer installs; v4 has its model and reward.
env_options: {version: v4}
methods:
  # The paper's method (section 4.3): each frame scored alone, exp(-kappa * mse), t = 450, one
  # source noise per episode. Locally the single-frame pocket model only where it knows every prompt.
  - {label: "TADPol (paper): one frame, raw", reward: tadpol, noise_level: 450, schedule: per-episode,
     pocket_variant: frame, paper_column: TADPol}
prompts:
  hopper: ["hopping forward", "jumping up", "try your best"]
profiles:
  paper: {steps: 1000000, seeds: [1, 2, 3]}
