# Paper Table 2: Walker2d, final x distance and total velocity, CLIP-SimPol vs TADPol vs Vid-TADPol,
# beside what survival alone does and the local form of TADPol that moves.
name: table2
title: "Table 2: Walker2d distance and velocity, CLIP-SimPol vs TADPol vs Vid-TADPol (RPO)"
table: table2
agent: rpo
envs: [walker2d]
env_options: {version: v4}   # the paper's Walker2d-v4
methods:
  - {label: CLIP-SimPol, reward: clip}
  - {label: "TADPol (paper): one frame, raw", reward: tadpol, noise_level: 450, schedule: per-episode,
     pocket_variant: frame, paper_column: TADPol}
  # The paper's video model varies the source noise over time (section 4.3).
  - {label: Vid-TADPol, reward: vid-tadpol, noise_level: 450, schedule: per-frame}
  # Not in the paper: 1 per step, no frames. How far staying alive alone carries a walker.
  - {label: Survival alone, reward: constant}
  - {label: "TADPol variant: two frames, contrastive sigmoid", reward: tadpol, noise_level: 450,
     schedule: per-episode, contrastive: true, options: {contrastive_form: sigmoid},
     pocket_variant: pair, profiles: [local]}
prompts:
  walker2d: "a stick figure walking across a grid floor"
profiles:
  paper: {steps: 1000000, seeds: [1, 2, 3]}
