# Beyond the paper: the dog in miniature. TD-MPC (the local `small` preset) on dog-stand trained
# only on the reward of the dog's pocket model (models/pocket/dog-stand-pair: two frames, captions
# from the dog's torso) for three of the paper's Dog prompts, beside TD-MPC on dog-stand's own
# reward and a random policy. The contrastive reward through a sigmoid is the form that moves
# agents in miniature (sweeps/pocket.yaml); the paper's raw exp(-kappa * mse) runs beside it at the
# paper's budget, and locally in a sweep of its own (pocket-dog-raw). The table asks whether each
# prompt's agents end in the posture their prompt names more than the other prompts' agents do,
# seed by seed.
name: pocket-dog
title: "Pocket TADPol on the dog: TD-MPC trained only on a text prompt, scored by a diffusion model trained here"
table: pocket-dog
# Each trial films its final policy (one dog episode: 500 agent steps); the contact sheet is cut from these.
video_frames: 500
agent: tdmpc
envs: [dog-stand]
# Every trial's env seen from the pocket model's camera, so that the films (and the contact sheet)
# of the env-reward trials show the same view as the text-reward ones.
env_options: {camera: profile}
methods:
  - {label: Environment Reward, reward: gt}
  - {label: TADPol pocket (contrastive), reward: tadpol, model: pocket, noise_level: 450, schedule: per-episode,
     contrastive: true, options: {contrastive_form: sigmoid}}
  # The paper's raw form beside it at the paper's budget; locally it runs on its own
  # (sweeps/pocket-dog-raw.yaml).
  - {label: TADPol pocket (raw), reward: tadpol, model: pocket, noise_level: 450, schedule: per-episode,
     profiles: [paper]}
prompts:
  dog-stand: ["a dog standing", "a dog standing on its hind legs", "a dog rolling on the ground"]
profiles:
  # 8000 env steps: 4000 agent steps (action repeat 2), the first 1000 of them random (seed steps):
  # about 12 env steps/s per trial, two at a time, on two shared cores (an iteration of 500 env
  # steps: ~15 s of rendering and pocket scoring, ~25 s of updates). A first look, far from what
  # TD-MPC needs to learn a pose on its own reward (100k+ env steps); `steps` is what to raise.
  # Evaluation every 8 iterations (4000 env steps) and at the end, 3 episodes.
  local: {steps: 8000, seeds: [0, 1], eval_every: 8}
  paper: {steps: 1000000, seeds: [1, 2, 3]}
