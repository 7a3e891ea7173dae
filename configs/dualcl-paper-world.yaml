# DualCL in the paper's world (the printed equations: solid arena, no -100 out-of-arena or speed
# penalty; dualcl/env/profiles.py). Everything else is configs/dualcl.yaml.
# Why not the release world (the project's default): there the team parks drones on the floor from
# the first phase of any from-scratch run (the release's individual -100 per step out-of-arena penalty
# with a team capture reward); in this world the drones fly the pursuit and pass phase 0 in 10.1 M
# frames (lab/dualcl.md, "Half the team parks on the floor"). Evaluate it in this world too
# (its heuristic rows: docs/results/paper-profile/).
# Changed from the paper, as in configs/dualcl.yaml: curriculum phase evaluations every 2.5 M frames
# (the paper gives no interval) with a fresh seed each time.
seed: 0
frames: 600000000          # env-steps (the goal: <= 8 h of training on a 2-core CPU)
device: cpu
workers: 2                 # data-parallel processes, one per core
threads: 1                 # torch threads per process
compile_env: true          # torch.compile the environment step
auto_precision: true       # bf16 where it is native (AMX), fp32 elsewhere: measured at start-up
episode_length: 800        # T (episodes are truncated at T, never terminated)
task:
  scenario: train          # "train" = 0-3 obstacles training distribution, or a test scenario name
  catch_radius: 0.12       # d_c [m]
  evader_speed: 2.4        # v_e [m/s]
world:
  profile: paper           # the printed world (dualcl/env/profiles.py); "release" = the authors' code's
rewards:                   # capture +10, collision -1 (the paper profile sets no speed or
  capture: 10.0            # out-of-arena penalty; unset = the profile's choice)
  collision: -1.0
  distance_shaping: false
  distance_weight: 1.0
ppo:
  num_envs: 2048
  rollout_steps: 64
  gamma: 0.995
  gae_lambda: 0.95
  clip: 0.1
  entropy_coef: 0.001
  value_coef: 1.0
  huber_delta: 10.0
  epochs: 4
  minibatches: 16
  lr: 0.0005
  max_grad_norm: 10.0
  normalize_advantages: true
  actor_hidden: [256, 128, 128]
  critic_hidden: [256, 128, 128]
  critic_input: heads      # one critic pass per env-step, 4 value outputs (instead of state + one-hot id)
  layernorm: true
  init_log_std: -0.5
  hover_bias: true
  value_norm: true
  value_norm_beta: 0.995
  obs_norm: false
  bf16: false              # (auto_precision sets both bf16 switches by measuring)
  bf16_rollout: false
  compile: true            # torch.compile the MLPs and the whole PPO loss (compiles for ~20-30 s)
  micro_batch: 1024        # env-steps per forward/backward pass (gradients accumulated)
eval_every_frames: 5000000
eval_episodes: 200
eval_seeds: [1000]
final_eval_episodes: 1000
final_eval_seeds: [0, 1, 2]
checkpoint_minutes: 5.0
max_minutes: 0.0           # 0 = stop only at `frames`
eval_deterministic: false  # evaluate the sampled policy as trained (true: the mean action)
curriculum:
  kind: dualcl
  mode: paper              # the paper's schedule, admission (uncaptured episodes) and Bernoulli mixing
  threshold: 0.98
  eval_every_frames: 2500000
  eval_episodes: 1000
  eval_deterministic: false # the phase is judged on the sampled policy, as trained (mean action: true)
  p: 0.7
  capacity: 2000
