# DACOOP (dualcl/policies/dacoop.py): the tuned release APF (configs/heuristics.yaml) whose obstacle
# weight mu and interaction weight lambda are chosen per drone and per step by a MAPPO policy with a
# categorical head over the grid mu in {0, 1} x lambda in {0.1, 0.3, 0.5, 0.7, 1.0, 1.5} (12 actions;
# the authors' release lists exactly this grid, miu_list / lamb_list in its baseline env, with
# index -> (mu[i // 6], lambda[i % 6])). The paper trains it with the same MAPPO backbone and
# hyperparameters: those of configs/mappo-target.yaml, copied below unchanged, on the CPU fast path.
# Task distribution: the training distribution (0-3 obstacles, grid spawns) at the target
# d_c = 0.12, v_e = 2.4, no curriculum. Why: DACOOP is the paper's learned baseline *without* the
# curricula (Table I sets it beside MAPPO+Intrinsic and DualCL), and unlike plain MAPPO it needs none to
# get a learning signal: every action flies an APF, which already captures at the target (our APF:
# 0.703 in 3-central-tower, docs/results/table.md; paper world 0.456, docs/results/paper-profile/table.md),
# so the sparse capture reward is reached from the first rollout. Measured in the paper world, the
# collision term wins first: the learner drops from 0.06 to ~0.03 capture at the target in its first
# 10 M frames while it learns to spread (lambda up; docs/results/dacoop-grid.py: every action held
# fixed), and the captures come back from ~170 M frames (0.156 (0.011) at 200 M; AMD EPYC). The
# release has no DACOOP training config (its DACOOP path, APF_convert, is commented out in the deleted
# hideandseek_circle_baseline.py), so this choice is ours, not the authors'.
# The APF's other weights (v_p, ranges, controller gains) are read from the profile's tuned weights
# file when the run starts and when its checkpoint is evaluated: retuning APF changes this run.
# Frame budget: 200 M (the DACOOP policy starts from APF's competence; extend with
# `dualcl train --resume RUN --frames N`). The project's run was extended to 400 M (`make baseline-dacoop`):
# it was still rising at 200 M; it was stopped by hand at 261.8 M, level from 225 M (training capture
# 0.23-0.25 in every 5 M bin; 3 x 1000 at the target: 0.219 (0.011); AMD EPYC; runs-kept/dacoop-paper-s0).
# The paper's / release's MAPPO hyperparameters (configs/mappo.yaml) on the CPU fast path
# (configs/mappo-cpu-fast.yaml: 2 workers, heads critic, compile, micro-batches), precision chosen by
# measurement (auto_precision), in the release world profile (the authors' code's world).
seed: 0
frames: 200000000          # env-steps
device: cpu
workers: 2                 # data-parallel processes, one per core
threads: 1                 # torch threads per process
compile_env: true          # torch.compile the environment step
auto_precision: true       # bf16 where it is native (AMX), fp32 elsewhere: measured at start-up
policy: dacoop             # the actor picks APF weights (dacoop grid below), not CTBR commands
dacoop:
  mu: [0.0, 1.0]           # obstacle weight
  lam: [0.1, 0.3, 0.5, 0.7, 1.0, 1.5]  # interaction weight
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
  bf16: false              # (auto_precision sets both bf16 switches by measuring)
  bf16_rollout: false
  compile: true            # torch.compile the MLPs and the whole PPO loss (compiles for ~20-30 s)
  micro_batch: 1024        # env-steps per forward/backward pass (gradients accumulated)
  action_type: categorical # DACOOP's discrete action: one grid index per drone
  num_actions: 12          # len(mu) x len(lam)
eval_every_frames: 5000000
eval_episodes: 200
eval_seeds: [1000]
final_eval_episodes: 1000
final_eval_seeds: [0, 1, 2]
checkpoint_minutes: 5.0
max_minutes: 0.0           # 0 = stop only at `frames`
eval_deterministic: false  # evaluate the sampled policy as trained (true: the mean action)
curriculum:
  kind: none
  mode: paper              # the paper's schedule, admission (uncaptured episodes) and Bernoulli mixing
  threshold: 0.98
  eval_every_frames: 2500000
  eval_episodes: 1000
  eval_deterministic: false # the phase is judged on the sampled policy, as trained (mean action: true)
  p: 0.7
  capacity: 2000
