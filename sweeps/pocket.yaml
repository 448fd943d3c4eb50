# Beyond the paper: TADPol in miniature with the pocket model trained here (models/pocket):
# RPO on Hopper trained only on the pocket reward for "hopping forward" and for "moving backward",
# raw (the paper's exp(-kappa * mse), kappa from the model card) and contrastive
# (sigmoid(scale * (mse_uncond - mse_cond)): positive, so falling never pays on a task that ends
# when the agent falls; scale from the model card: 1 / its median caption effect on its training frames),
# beside the environment reward and a random policy. A miniature of Table 1 and of section 4.4.
name: pocket
title: "Pocket TADPol on Hopper: RPO trained only on a text prompt, scored by a diffusion model trained here"
table: pocket
agent: rpo
envs: [hopper]
methods:
  - {label: Environment Reward, reward: gt}
  - {label: TADPol pocket (raw), reward: tadpol, model: pocket, noise_level: 450, schedule: per-episode}
  - {label: TADPol pocket (contrastive), reward: tadpol, model: pocket, noise_level: 450, schedule: per-episode,
     contrastive: true, options: {contrastive_form: sigmoid}}
prompts:
  hopper: ["hopping forward", "moving backward"]
profiles:
  local: {steps: 40960, seeds: [0, 1, 2]}
  paper: {steps: 1000000, seeds: [1, 2, 3]}
