# Paper Table 1: ground-truth returns of RPO trained on the env's reward and on TADPol alone.
name: table1
title: "Table 1: ground-truth returns, Environment Reward vs TADPol (RPO)"
table: table1
agent: rpo
envs: [hopper, walker2d, inverted-double-pendulum]
methods:
  - {label: Environment Reward, reward: gt}
  - {label: TADPol, reward: tadpol, noise_level: 450, schedule: per-episode}
prompts:
  hopper: "a one-legged stick figure jumping forward over a grid floor"
  walker2d: "a stick figure walking across a grid floor"
  inverted-double-pendulum: "a stick balancing vertically"
profiles:
  paper: {steps: 1000000, seeds: [1, 2, 3]}
