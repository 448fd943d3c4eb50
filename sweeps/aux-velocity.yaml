# Paper appendix B.4: TADPol plus an unscaled horizontal speed reward bounded to [0.2, 1.0].
name: aux-velocity
title: "Auxiliary velocity reward (appendix B.4): dog, TD-MPC, TADPol with and without it"
table: ablation
agent: tdmpc
envs: [dog-run]
# pocket_variant: frame: the paper's TADPol scores one frame; the dog's pocket model is a two-frame
# one, so locally these rows score with the tiny model, as their committed results did.
methods:
  - {label: TADPol, reward: tadpol, pocket_variant: frame}
  - {label: TADPol + velocity, reward: tadpol, velocity_weight: 1.0, pocket_variant: frame}
  # The paper's baseline: the speed bonus alone (no text), which does not look like running.
  - {label: velocity only, reward: none, velocity_weight: 1.0}
prompts:
  dog-run: ["a dog walking", "a dog rolling on the ground"]
profiles:
  local: {steps: 4000, seeds: [0]}
  paper: {steps: 1000000, seeds: [1, 2, 3]}
