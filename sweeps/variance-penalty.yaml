# Paper appendix A.2: the variance penalty r_t - c1 * exp(-c2 * Var(r_<=t)). With an unaligned
# prompt the agent learns to end episodes early: episode length is the signal. The paper gives no
# values for c1, c2; these make the penalty ~c1 while the alignment scores barely vary (their
# variance well under 1/c2) and vanish once they do.
name: variance-penalty
title: "Variance penalty (appendix A.2): aligned vs unaligned prompts, Hopper, TADPol"
table: ablation
agent: rpo
envs: [hopper]
methods:
  - {label: TADPol, reward: tadpol}
  - {label: TADPol + variance penalty, reward: tadpol, c1: 0.5, c2: 1000.0}
prompts:
  hopper: ["a one-legged stick figure jumping forward over a grid floor", "a bowl of ramen on a wooden table"]
profiles:
  paper: {steps: 1000000, seeds: [1, 2, 3]}
