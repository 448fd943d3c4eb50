# Paper Table 1: ground-truth returns of RPO trained on the env's reward and on TADPol alone,
# beside what survival alone earns and the forms of the reward beyond the paper's.
name: table1
title: "Table 1: ground-truth returns, Environment Reward vs TADPol (RPO)"
table: table1
agent: rpo
envs: [hopper, walker2d, inverted-double-pendulum]
# The paper's versions: Hopper-v3 (needs mujoco-py, which no longer installs: v4 has its model
# and reward), Walker2d-v4, InvertedDoublePendulum-v4.
env_options: {version: v4}
methods:
  - {label: Environment Reward, reward: gt}
  # Not in the paper: 1 per step, no frames. What staying alive alone earns on these tasks.
  - {label: Survival alone, reward: constant}
  # The paper's method (section 4.3): each frame scored alone, exp(-kappa * mse), t = 450 with one
  # source noise per episode. Locally: the env's single-frame pocket model where it has one.
  - {label: "TADPol (paper): one frame, raw", reward: tadpol, noise_level: 450, schedule: per-episode,
     pocket_variant: frame, paper_column: TADPol}
  # The authors' released code: t ~ U[400, 500) per episode, fresh source noise every step, the
  # symlog sum of the prompt's effect on the prediction and on the error.
  - {label: "TADPol (authors' code)", reward: tadpol, reward_preset: authors, pocket_variant: frame}
  # Beyond the paper, the form that moves agents in miniature (sweeps/pocket.yaml): two frames
  # (the model sees motion) and the contrastive reward through a sigmoid. Pocket models only.
  - {label: "TADPol variant: two frames, contrastive sigmoid", reward: tadpol, noise_level: 450,
     schedule: per-episode, contrastive: true, options: {contrastive_form: sigmoid},
     pocket_variant: pair, envs: [hopper, walker2d], profiles: [local]}
prompts:
  hopper: "a one-legged stick figure jumping forward over a grid floor"
  walker2d: "a stick figure walking across a grid floor"
  inverted-double-pendulum: "a stick balancing vertically"
profiles:
  paper: {steps: 1000000, seeds: [1, 2, 3]}
