# Beyond the paper: sweeps/pocket.yaml's text rewards at twice its local budget. At 40960 steps
# (pocket.yaml) the contrastive "moving backward" agents stood still (in a run of it on another
# machine, one seed of three went backward), which surviving pays for too, and the raw-reward
# agents stood still on both prompts; this asks whether that was the budget.
name: pocket-2x
title: "Pocket TADPol on Hopper, raw and contrastive rewards, twice the local budget: hopping forward vs moving backward"
table: pocket
agent: rpo
envs: [hopper]
methods:
  - {label: TADPol pocket (raw), reward: tadpol, model: pocket, noise_level: 450, schedule: per-episode}
  - {label: TADPol pocket (contrastive), reward: tadpol, model: pocket, noise_level: 450, schedule: per-episode,
     contrastive: true, options: {contrastive_form: sigmoid}}
prompts:
  hopper: ["hopping forward", "moving backward"]
profiles:
  local: {steps: 81920, seeds: [0, 1, 2], eval_every: 4}
  paper: {steps: 1000000, seeds: [1, 2, 3]}
