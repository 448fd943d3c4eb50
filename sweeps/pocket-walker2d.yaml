# Beyond the paper: sweeps/pocket-2x.yaml on Walker2d, with the Walker2d pocket model (camera
# `near`; held-out caption accuracy 0.78 at t = 450, contrastive speed correlations 0.74 / 0.75:
# results/local/pocket_eval_walker2d.md). RPO trained only on the contrastive pocket reward for
# "walking forward" and for "moving backward" (sigmoid form, scale from the model card), beside
# the environment reward and a random policy, at the budget where every Hopper seed went the way
# its prompt says.
name: pocket-walker2d
title: "Pocket TADPol on Walker2d: RPO trained only on a text prompt, scored by a diffusion model trained here"
table: pocket
agent: rpo
envs: [walker2d]
methods:
  - {label: Environment Reward, reward: gt}
  - {label: TADPol pocket (contrastive), reward: tadpol, model: pocket, noise_level: 450, schedule: per-episode,
     contrastive: true, options: {contrastive_form: sigmoid}}
prompts:
  walker2d: ["walking forward", "moving backward"]
profiles:
  local: {steps: 81920, seeds: [0, 1, 2], eval_every: 4}
  paper: {steps: 1000000, seeds: [1, 2, 3]}
