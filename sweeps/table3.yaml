# Paper Table 3: the dog (grass floor), "a dog walking", TD-MPC; ground-truth dog-run reward.
name: table3
title: "Table 3: dog, \"a dog walking\", TD-MPC: CLIP-SimPol vs LIV vs Text2Reward vs TADPol"
table: table3
agent: tdmpc
envs: [dog-run]
methods:
  - {label: CLIP-SimPol, reward: clip}
  - {label: LIV, reward: liv}
  - {label: Text2Reward, reward: text2reward}
  # Not a baseline: the local stand-in that restates dm_control's own walk reward (speed
  # tolerance, torso height, uprightness), i.e. knows the ground truth. Named so everywhere.
  - {label: "Text2Reward (oracle-like stand-in)", reward: text2reward, options: {variant: oracle-like},
     profiles: [local]}
  - {label: "TADPol (paper): one frame, raw", reward: tadpol, noise_level: 450, schedule: per-episode,
     pocket_variant: frame, paper_column: TADPol}
  # The authors' released code: t ~ U[400, 500) per episode, fresh source noise every step, the
  # symlog sum of the prompt's effect on the prediction and on the error.
  - {label: "TADPol (authors' code)", reward: tadpol, reward_preset: authors, pocket_variant: frame}
  # Beyond the paper, locally: the dog's pocket model (two frames; its captions know "a dog
  # walking") with the contrastive reward through a sigmoid, the form that moves agents in miniature.
  - {label: "TADPol variant: dog pocket model, two frames, contrastive sigmoid", reward: tadpol,
     noise_level: 450, schedule: per-episode, contrastive: true, options: {contrastive_form: sigmoid},
     pocket_variant: pair, profiles: [local]}
prompts:
  dog-run: "a dog walking"
profiles:
  # Evaluation (3 dog episodes of planning) every 4 iterations (2000 env steps) and at the end.
  local: {steps: 4000, seeds: [0], eval_every: 4}
  paper: {steps: 1000000, seeds: [1, 2, 3]}
