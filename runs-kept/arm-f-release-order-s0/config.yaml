seed: 0
frames: 617480192
device: cpu
threads: 1
workers: 2
episode_length: 800
world:
  profile: paper
  evader_law: null
  evader_sees_drones: null
  substeps: null
  clip_actions: null
  body_mass: null
  body_arm_length: null
  angular_damping: null
  drone_radius: null
  drone_half_height: null
  drone_contact: null
  downwash: null
  solid_arena: null
  layout_weighting: null
  dt: 0.016
  mass_scale:
  - 1.0
  - 1.0
  thrust_scale:
  - 1.0
  - 1.0
  rotor_tau_scale:
  - 1.0
  - 1.0
  action_latency:
  - 0
  - 0
  pos_noise: 0.0
  vel_noise: 0.0
task:
  scenario: train
  catch_radius: 0.12
  evader_speed: 2.4
policy: mappo
dacoop:
  mu:
  - 0.0
  - 1.0
  lam:
  - 0.1
  - 0.3
  - 0.5
  - 0.7
  - 1.0
  - 1.5
init_from: null
rewards:
  capture: 10.0
  collision: -1.0
  speed_penalty: null
  speed_penalty_value: -100.0
  speed_penalty_reads: null
  out_of_arena_penalty: null
  out_of_arena_value: -100.0
  distance_shaping: true
  distance_weight: 1.0
  distance_shaping_kind: team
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
  actor_lr_scale: 1.0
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
  bf16: false
  bf16_rollout: false
  compile: true
  micro_batch: 1024
  action_type: gaussian
  num_actions: 12
  model: mlp
  policy_loss_scale: null
curriculum:
  kind: dualcl
  mode: paper
  schedule: release
  rows: null
  threshold: 0.98
  start_phase: 0
  eval_every_frames: 2500000
  eval_episodes: 1000
  eval_seed: 5000
  eval_deterministic: false
  judge_by_count: false
  adaptive_after: 0
  min_step:
  - 0.005
  - 0.05
  grow_after: 0
  failing_class_share: 0.0
  distance_reward_until_phase: 19
  p: 0.7
  capacity: 2000
  admission: null
  mixing: null
  replay_from: null
  archive_score: none
  archive_beta: 0.3
  archive_rho: 0.3
compile_env: true
auto_precision: true
eval_every_frames: 5000000
eval_episodes: 200
eval_seeds:
- 1000
final_eval_episodes: 1000
final_eval_seeds:
- 0
- 1
- 2
eval_deterministic: false
checkpoint_minutes: 5.0
max_minutes: 0.0
logging:
  wandb: 'off'
