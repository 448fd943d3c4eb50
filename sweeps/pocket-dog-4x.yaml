# Beyond the paper: is the local budget or the pocket reward what keeps the dog down? At 8000 and
# 16000 env steps no agent stayed on its feet, the environment reward's included. Here TD-MPC on
# dog-stand's own reward and on "a dog standing" from the pocket model, one seed each, at four times
# pocket-dog's budget.
name: pocket-dog-4x
title: "The dog at four times the local budget: TD-MPC on dog-stand's reward vs on \"a dog standing\""
table: pocket-dog
video_frames: 500
agent: tdmpc
envs: [dog-stand]
env_options: {camera: profile}
# A check of the local budget only: at the paper's budget this grid is part of pocket-dog's.
methods:
  - {label: Environment Reward, reward: gt, profiles: [local]}
  - {label: TADPol pocket (contrastive), reward: tadpol, model: pocket, noise_level: 450, schedule: per-episode,
     contrastive: true, options: {contrastive_form: sigmoid}, profiles: [local]}
prompts:
  dog-stand: ["a dog standing"]
profiles:
  # 32000 env steps (16000 agent steps, the first 1000 random); evaluation every 32 iterations
  # (16000 env steps) and at the end, 3 episodes. The committed run took 22 minutes for the two
  # trials side by side on two cores (about 36 and 25 env steps/s: the text reward renders and scores).
  local: {steps: 32000, seeds: [0], eval_every: 32}
