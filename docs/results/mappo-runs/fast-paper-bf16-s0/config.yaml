seed: 0
frames: 40000000
device: cpu
threads: 1
workers: 2
episode_length: 800
task:
  scenario: empty
  catch_radius: 0.3
  evader_speed: 1.0
rewards:
  capture: 10.0
  collision: -1.0
  speed_penalty: false
  speed_penalty_value: -100.0
  out_of_arena_penalty: false
  out_of_arena_value: -100.0
  distance_shaping: false
  distance_weight: 1.0
ppo:
  num_envs: 256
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
  adam_eps: 1.0e-05
  max_grad_norm: 10.0
  normalize_advantages: true
  actor_hidden:
  - 256
  - 128
  - 128
  critic_hidden:
  - 256
  - 128
  - 128
  layernorm: true
  critic_input: heads
  init_log_std: -0.5
  hover_bias: true
  value_norm: true
  value_norm_beta: 0.995
  obs_norm: false
  bf16: true
  bf16_rollout: true
  compile: true
  micro_batch: 0
compile_env: true
eval_every_frames: 2000000
eval_episodes: 200
eval_seeds:
- 1000
final_eval_episodes: 1000
final_eval_seeds:
- 0
- 1
- 2
eval_deterministic: false
checkpoint_minutes: 3.0
max_minutes: 30.0
