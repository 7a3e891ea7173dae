# The point-5 task of issue #4 (Empty, d_c = 0.3 m, v_e = 1.0 m/s, paper rewards + the release's
# distance shaping; = mappo-empty-easy-shaped.yaml) on the FAST path of a 2-core CPU: 2 data-parallel
# worker processes with 1 thread each, torch.compile of the env step / the MLPs / the whole PPO loss,
# the "heads" critic and bf16 autocast (AMX). Paper hyperparameters otherwise, num_envs = 256.
# fp32 twin: --set ppo.bf16=false --set ppo.bf16_rollout=false
seed: 0
frames: 9000000
max_minutes: 30.0
device: cpu
threads: 1                 # per worker process
workers: 2                 # data-parallel processes, one per core (dualcl/train/parallel.py)
compile_env: true
episode_length: 800
world:
  profile: paper          # trained before the world profiles existed: today's paper world
task:
  scenario: empty
  catch_radius: 0.3
  evader_speed: 1.0
rewards:
  capture: 10.0
  collision: -1.0
  distance_shaping: true     # the release's switch: -distance_weight * (drone-evader distance) per step and drone
  distance_weight: 1.0
ppo:
  num_envs: 256
  rollout_steps: 64
  gamma: 0.995
  gae_lambda: 0.95
  clip: 0.1
  entropy_coef: 0.001
  huber_delta: 10.0
  epochs: 4
  minibatches: 16
  lr: 0.0005
  max_grad_norm: 10.0
  actor_hidden: [256, 128, 128]
  critic_hidden: [256, 128, 128]
  critic_input: heads      # one MLP, 4 value heads: ~1.5x faster here than state+one-hot-id (see networks.py)
  value_norm: true
  value_norm_beta: 0.995
  bf16: true
  bf16_rollout: true
  compile: true
eval_every_frames: 1000000
eval_episodes: 200
eval_seeds: [1000]
final_eval_episodes: 1000
final_eval_seeds: [0, 1, 2]
checkpoint_minutes: 3.0
