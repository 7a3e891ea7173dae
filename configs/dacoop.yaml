# DACOOP (dualcl/policies/dacoop.py): the tuned APF of the run's world profile
# (dualcl/policies/data/heuristics*.yaml) whose obstacle weight mu and interaction weight lambda are
# chosen per drone and per step by a MAPPO policy with a categorical head over a (mu, lambda) grid.
# The recipe, each choice with its source (evidence and the authors' code: lab/dacoop-sources.md):
# - Learner: MAPPO with DualCL's hyperparameters (the DualCL paper, which says so; DACOOP itself
#   uses D3QN), on the CPU fast path (configs/mappo-cpu-fast.yaml: 2 workers, heads critic, compile,
#   micro-batches), precision chosen by measurement (auto_precision).
# - Grid: 3 obstacle gains x 8 lambdas = 24 actions, dense at small lambda, DACOOP's own count (its
#   code: 3 eta x 8 lambda, index -> (eta[i // 8], lambda[i % 8])). The values are ours: mu 0 (no
#   obstacle term, as DACOOP's eta 0) and both profiles' tuned gains 0.5 (paper) and 1.0 (release);
#   lambda from 0.05 to 1.0, since only small lambdas catch in our worlds. The grid holds the tuned
#   APF of both profiles: (0.5, 0.3) paper, (1.0, 0.3) release. (The release's own grid, the code's
#   default, is 2 x 6: mu {0, 1} x lambda {0.1 .. 1.5}.)
# - Start: ours, not DACOOP's (DACOOP starts from random weights and uniform-random actions, below
#   its fixed APF). The fresh actor gives probability start_prob to the tuned APF's grid index and the
#   rest evenly, for every observation, so the chooser starts where the APF is good and its greedy
#   action at the start is the tuned APF exactly (dacoop.start: tuned).
# - Reward: the DualCL paper's (+10 to every drone on each captured step, -1 per drone-step of
#   obstacle contact) plus DACOOP-A's closing-in term r_app = (d_prev - d) / d_c per drone per step,
#   at its unit weight (DACOOP-A's code: (d_prev - d) / 200 mm, 200 mm its d_c; ours: the task's d_c).
#   Why: the paper's two terms pay only for staying out of contact when no capture follows, so a
#   chooser learns to spread first; r_app pays for closing in at every step.
# - Task: the training distribution (0-3 obstacles, grid spawns) at the target d_c = 0.12, v_e = 2.4,
#   no curriculum (ours: the DualCL paper sets DACOOP beside the curriculum-free learners, and every
#   action flies an APF that already captures there, so the capture reward is reached from the first
#   rollout). The release has no DACOOP training config.
# - Evaluation: the sampled index, as trained (the code's default); `dualcl eval --deterministic`
#   plays the most probable index, as DACOOP evaluates (argmax Q).
# - World profile: release unless set (`--set world.profile=paper`); the APF's other weights (v_p,
#   ranges, controller gains) are read from the profile's tuned weights file when the run starts and
#   when its checkpoint is evaluated: retuning APF changes this run.
# Frame budget: the code's default `frames`; extend with `dualcl train --resume RUN --frames N`.
# Everything not set here is the code's default (configs/mappo.yaml).
workers: 2                 # data-parallel processes, one per core
threads: 1                 # torch threads per process
compile_env: true          # torch.compile the environment step
auto_precision: true       # bf16 where it is native (AMX), fp32 elsewhere: measured at start-up
policy: dacoop             # the actor picks APF weights (the `dacoop` grid), not CTBR commands
dacoop:
  mu: [0.0, 0.5, 1.0]                                 # obstacle gain: none, paper's tuned, release's tuned
  lam: [0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0]      # interaction weight, dense at small lambda
  start: tuned             # the fresh actor's start: start_prob on the tuned APF's index (ours)
  start_prob: 0.9          # the other 23 actions get 0.1 / 23 each
rewards:
  approach_weight: 1.0     # DACOOP-A's r_app = (d_prev - d) / d_c per drone per step, unit weight
ppo:
  critic_input: heads      # one critic pass per env-step, 4 value outputs (instead of state + one-hot id)
  compile: true            # torch.compile the MLPs and the whole PPO loss (compiles for ~20-30 s)
  micro_batch: 1024        # env-steps per forward/backward pass (gradients accumulated)
  action_type: categorical # DACOOP's discrete action: one grid index per drone
  num_actions: 24          # = len(mu) x len(lam)
curriculum:
  eval_every_frames: 2500000
