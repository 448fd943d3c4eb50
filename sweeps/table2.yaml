# Paper Table 2: Walker2d, final x distance and total velocity, CLIP-SimPol vs TADPol vs Vid-TADPol.
name: table2
title: "Table 2: Walker2d distance and velocity, CLIP-SimPol vs TADPol vs Vid-TADPol (RPO)"
table: table2
agent: rpo
envs: [walker2d]
methods:
  - {label: CLIP-SimPol, reward: clip}
  - {label: TADPol, reward: tadpol, noise_level: 450, schedule: per-episode}
  # The paper's video model varies the source noise over time (section 4.3).
  - {label: Vid-TADPol, reward: vid-tadpol, noise_level: 450, schedule: per-frame}
prompts:
  walker2d: "a stick figure walking across a grid floor"
profiles:
  paper: {steps: 1000000, seeds: [1, 2, 3]}
