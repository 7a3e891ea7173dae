# Arm (f) of "DualCL learns by itself" (issue 37; not the paper's method): the control's config
# (configs/dualcl-paper-world.yaml, the paper's method in the paper world) with the release's order
# and first-stage reward, from scratch:
# - schedule release: d_c 0.5 -> 0.12 at v_e 1.3, then v_e 1.3 -> 2.4 at d_c 0.12 (the authors'
#   hand-run chain brought d_c down at a low v_e before raising v_e; /work/shared/release-training.md)
#   instead of the paper's v_e first, then d_c;
# - the release's team distance reward (-min_dist to every drone while the team is farther than d_c)
#   on every row before the target row 19, off there (the release switched it off after v_e 2.4).
# Admission, mixing, networks and every other setting stay the control's.
base: ../../configs/dualcl-paper-world.yaml
frames: 617480192          # the control's frames at its phase-19 checkpoint: compared at equal frames
curriculum:
  schedule: release
  distance_reward_until_phase: 19
rewards:
  distance_shaping: true
  distance_shaping_kind: team
