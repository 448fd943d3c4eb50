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
  - {label: TADPol, reward: tadpol, noise_level: 450, schedule: per-episode}
prompts:
  dog-run: "a dog walking"
profiles:
  local: {steps: 4000, seeds: [0]}
  paper: {steps: 1000000, seeds: [1, 2, 3]}
