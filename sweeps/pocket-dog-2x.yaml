# Beyond the paper: sweeps/pocket-dog.yaml's standing and hind-legs prompts at twice its local
# budget. At 8000 env steps one "hind legs" seed of two held the highest torso pitch of the three
# prompts and no agent stayed on its feet, the environment reward's included; this asks whether
# the two prompts part further with the budget: the hind-legs agents' torso pitch above the
# standing agents', the standing agents' torso height above the hind-legs agents'.
name: pocket-dog-2x
title: "Pocket TADPol on the dog, twice the local budget: TD-MPC on \"a dog standing\" vs \"a dog standing on its hind legs\""
table: pocket-dog
video_frames: 500
agent: tdmpc
envs: [dog-stand]
env_options: {camera: profile}
# A check of the local budget only: at the paper's budget this grid is part of pocket-dog's.
methods:
  - {label: TADPol pocket (contrastive), reward: tadpol, model: pocket, noise_level: 450, schedule: per-episode,
     contrastive: true, options: {contrastive_form: sigmoid}, profiles: [local]}
prompts:
  dog-stand: ["a dog standing", "a dog standing on its hind legs"]
profiles:
  # 16000 env steps (8000 agent steps, the first 1000 random). The committed run took 19 minutes for
  # the four trials, two at a time on two cores (about 30 env steps/s per trial: a faster machine
  # than pocket-dog's 12). Evaluation every 16 iterations (8000 env steps) and at the end, 3 episodes.
  local: {steps: 16000, seeds: [0, 1], eval_every: 16}
