# Profiles: how a sweep runs on one kind of machine. Sweeps may override steps and seeds.
local:
  description: >-
    Two-core test mode, tiny budgets: TADPol uses the pocket models trained here (models/pocket)
    where one exists for the env and knows all the prompts of the method; other text rewards come from stub and tiny
    untrained reward models, which test the pipeline end to end, not the paper's claims.
  reward_profile: local        # tiny models written on first use under $TADPOL_CACHE
  frame_size: 32               # the tiny models' native size; rendering + scoring fit 2 cores
  steps: 16384                 # eight RPO rollouts of 2048 steps
  seeds: [0]
  trial_cpus: 1
  max_concurrent_trials: 2
  service_gpus: 0
  service_replicas: 2          # one per core: a text-reward trial waits on its scoring, and one
                               # actor scores on one core (two pocket-reward Walker2d trials: 57
                               # -> 75 env steps/s each, the same rows)
  eval_every: 1
  eval_episodes: 3
  tdmpc_preset: small          # TD-MPC sized for a CPU
  stand_in: true
  pocket: true                 # TADPol uses the env's committed pocket model where it knows all the prompts
paper:
  description: >-
    The paper's budgets and real weights (Stable Diffusion 2.1 base, OpenCLIP ViT-bigG-14, ...),
    reward services on GPUs of a Ray cluster.
  reward_profile: paper
  frame_size: 512
  steps: 1000000
  seeds: [1, 2, 3]
  trial_cpus: 2
  max_concurrent_trials: 0
  service_gpus: 1
  eval_every: 10
  eval_episodes: 10
  tdmpc_preset: dog            # the TD-MPC paper's dog settings
rehearsal:
  description: >-
    The paper profile rehearsed on one machine: the paper's code path, trial grid (every seed),
    model ids (resolved from a hub cache of stand-in weights, tadpol/rewards/stand_ins.py) and
    GPU-reserving services on a local multi-node Ray cluster (`python -m study rehearse`), with
    only the settings below changed so that every paper sweep runs on 2 cores in minutes.
    It tests that the paper's job runs, not the paper's claims.
  rehearses: paper
  steps: 512                   # budget: one RPO iteration, of the rollout below
  hyperparameters:             # over each agent's preset
    rpo: {rollout_steps: 512}  # budget: a quarter of the paper's 2048-step rollout (its frames
                               # are most of a rehearsal's scoring)
  tdmpc_steps: 2500            # budget: TD-MPC small's 2000 seed env steps, then one 500-step rollout
  frame_size: 32               # 512-pixel frames cost ~256x the rendering and scoring of 32
  eval_episodes: 1             # budget: one deterministic episode per evaluation (paper: 10)
  tdmpc_preset: small          # the dog preset's planner (512 samples x 8 iterations) and batch 2048 do not fit 2 cores
  stand_in: true
