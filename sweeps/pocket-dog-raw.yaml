# Beyond the paper: sweeps/pocket-dog.yaml's grid with the paper's raw reward form in place of the
# contrastive one: exp(-kappa * mse) of the dog pocket model's noise prediction under the prompt,
# kappa from the model's card. pocket-dog left it out of its own run to fit the local budget; run
# on its own at the same budget and seeds, it stands beside pocket-dog's contrastive rows (its
# environment-reward row is not run again; the random policy's row is the table layout's own).
name: pocket-dog-raw
title: "Pocket TADPol on the dog, the paper's raw reward form: TD-MPC trained only on a text prompt"
table: pocket-dog
video_frames: 500
agent: tdmpc
envs: [dog-stand]
env_options: {camera: profile}
# Local only: at the paper's budget pocket-dog runs this method beside its contrastive one.
methods:
  - {label: TADPol pocket (raw), reward: tadpol, model: pocket, noise_level: 450, schedule: per-episode,
     profiles: [local]}
prompts:
  dog-stand: ["a dog standing", "a dog standing on its hind legs", "a dog rolling on the ground"]
profiles:
  # pocket-dog's budget: 8000 env steps (4000 agent steps, the first 1000 random), evaluation
  # every 8 iterations (4000 env steps) and at the end, 3 episodes. The committed run took 16
  # minutes for the six trials, two at a time on two cores.
  local: {steps: 8000, seeds: [0, 1], eval_every: 8}
