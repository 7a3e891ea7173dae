# THE FAST PATH on a small CPU (configs/mappo.yaml + the speed switches; README "Training on a CPU";
# 26.0 k env-steps/s on a 2-core Xeon with AMX, docs/results/train-bench.md): 2 data-parallel
# workers, the "heads" critic, bf16 autocast, torch.compile, micro-batches of 1024 env-steps.
# Below: MAPPO with the paper's / release's defaults (reference-notes "Learning"): 2048 envs x 64 steps,
# 4 epochs x 16 minibatches, clip 0.1, entropy 0.001, GAE lambda 0.95, gamma 0.995, Adam 5e-4,
# grad-norm clip 10, [256, 128, 128] MLPs with LayerNorm, Huber value loss (delta 10),
# value normalisation (beta 0.995). Task: the training distribution at the target d_c / v_e.
# Every key of dualcl.train.trainer.TrainConfig / dualcl.train.mappo.MAPPOConfig may appear here;
# an unknown key is refused.
seed: 0
frames: 200000000          # env-steps
device: cpu
workers: 2                 # data-parallel processes, one per core
threads: 1                 # torch threads per process
compile_env: true          # torch.compile the environment step
episode_length: 800        # T (episodes are truncated at T, never terminated)
task:
  scenario: train          # "train" = 0-3 obstacles training distribution, or a test scenario name
  catch_radius: 0.12       # d_c [m]
  evader_speed: 2.4        # v_e [m/s]
world:
  profile: release         # the authors' code's world (dualcl/env/profiles.py); "paper" = the printed one
rewards:                   # capture +10, collision -1; the release's -100 speed and out-of-arena
  capture: 10.0            # penalties come with the release profile (unset = the profile's choice)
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
  bf16: true               # bf16 autocast in the update (AMX CPUs / CUDA)
  bf16_rollout: true       # ... and in rollout inference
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
