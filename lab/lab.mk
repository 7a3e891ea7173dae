# The research programme's recipes: the training chains behind the kept runs (runs-kept/) and the
# shipped policies (docs/results/*-policy), each started in the background with nohup or resumed where
# its run folder (or its kept copy) has a checkpoint. Included by the Makefile, which defines
# BIN, setup, keep and resume; every target here runs from the repository root (`make TARGET`).
# The journal behind each recipe: lab/README.md.

.PHONY: mappo-intrinsic-legs dualcl-narrow dualcl-posts dualcl-posts-target dualcl-cage dualcl-assigned \
  dualcl-lid

# Issue 10: the comparison's learned baselines, one training seed each, in the DualCL run's world
# (paper). `make baseline-NAME` (NAME: mappo-target, mappo-external, mappo-intrinsic, dacoop) starts
# runs/NAME-paper-s0 in the background, or resumes it (from runs-kept/ where runs/ lacks it); log
# runs/NAME-paper-s0.log; keep it with `make keep RUN=runs/NAME-paper-s0 TRAIN_CMD="..."`.
# Frame budgets: MAPPO+Intrinsic the DualCL run's final 617,480,192 frames (its 480 min);
# MAPPO and MAPPO+External 50 M (the paper reports ~0 for both: the curve has to show no progress,
# not reach a number); DACOOP 400 M: its config's 200 M, extended because its curve was still rising
# there (target evaluations 0.065 -> 0.16 over its last 20 M frames; 3 x 1000 at 200 M: 0.156 (0.011)).
# The kept run stopped by hand at 261.8 M, level from 225 M (training capture 0.23-0.25 in every 5 M
# bin; 3 x 1000 at 261.8 M: 0.219 (0.011); AMD EPYC); this target resumes it to 400 M if asked.
FRAMES_mappo-target ?= 50000000
FRAMES_mappo-external ?= 50000000
FRAMES_mappo-intrinsic ?= 617480192
FRAMES_dacoop ?= 400000000
# MAPPO+Intrinsic follows the DualCL run's recipe frame for frame, its one hand-made change included:
# the learning rate 5e-4 -> 2e-4 from 354,942,976 frames (runs-kept/dualcl-paper-s0/changes.csv).
# One call runs both legs in the background: to the drop, then (only where the first leg got there, not
# where it was stopped: a SIGTERM'd run exits 0 too) on at the lower rate to the end.
LR_DROP_FRAMES ?= 354942976
LR_DROP ?= 0.0002
MI_RUN := runs/mappo-intrinsic-paper-s0
MI_FRAMES = $$($(BIN)/python -c "import json; print(json.load(open('$(MI_RUN)/checkpoint.json'))['counters']['frames'])")
baseline-mappo-intrinsic: setup
	test -e $(MI_RUN) || test ! -d runs-kept/mappo-intrinsic-paper-s0 || \
	  { mkdir -p runs && cp -r runs-kept/mappo-intrinsic-paper-s0 runs/; }
	mkdir -p runs && nohup $(MAKE) --no-print-directory mappo-intrinsic-legs >> $(MI_RUN).log 2>&1 &
	@echo "training runs/mappo-intrinsic-paper-s0 in the background; log: runs/mappo-intrinsic-paper-s0.log"

mappo-intrinsic-legs:
	if [ ! -f $(MI_RUN)/checkpoint.json ]; then \
	  $(BIN)/dualcl train --config configs/mappo-intrinsic.yaml --set world.profile=paper \
	    --set frames=$(LR_DROP_FRAMES) --run-dir $(MI_RUN); \
	elif [ $(MI_FRAMES) -lt $(LR_DROP_FRAMES) ]; then \
	  $(BIN)/dualcl train --resume $(MI_RUN) --frames $(LR_DROP_FRAMES); fi
	if [ -f $(MI_RUN)/checkpoint.json ] && [ $(MI_FRAMES) -ge $(LR_DROP_FRAMES) ]; then \
	  $(BIN)/dualcl train --resume $(MI_RUN) --frames $(FRAMES_mappo-intrinsic) --set ppo.lr=$(LR_DROP); \
	else echo "mappo-intrinsic-legs: stopped before $(LR_DROP_FRAMES) frames; make baseline-mappo-intrinsic goes on"; fi

baseline-%: setup
	test -f configs/$*.yaml
	test -e runs/$*-paper-s0 || test ! -d runs-kept/$*-paper-s0 || { mkdir -p runs && cp -r runs-kept/$*-paper-s0 runs/; }
	if [ -f runs/$*-paper-s0/checkpoint.json ]; then \
	  nohup $(BIN)/dualcl train --resume runs/$*-paper-s0 --frames $(FRAMES_$*) >> runs/$*-paper-s0.log 2>&1 & \
	else \
	  nohup $(BIN)/dualcl train --config configs/$*.yaml --set world.profile=paper --set frames=$(FRAMES_$*) \
	    --run-dir runs/$*-paper-s0 >> runs/$*-paper-s0.log 2>&1 & \
	fi
	@echo "training runs/$*-paper-s0 in the background; log: runs/$*-paper-s0.log"

# Issue 9, item 5: DualCL with the narrower [128, 64, 64] actor and critic (1.83x the paper width's
# env-steps/s in bf16, 2.39x in fp32 on an Intel Xeon with AMX, docs/results/train-bench.md; 1.64x in
# bf16 on an AMD EPYC with AVX-512 BF16, lab/dualcl.md), otherwise the DualCL run's config
# and seed: does the narrow network reach the paper width's phases and capture rates, in fewer minutes?
# Starts runs/dualcl-narrow-paper-s0 in the background or resumes it (from runs-kept/ where runs/ lacks
# it); log runs/dualcl-narrow-paper-s0.log.
NARROW_RUN := runs/dualcl-narrow-paper-s0
NARROW_NET := --set 'ppo.actor_hidden=[128,64,64]' --set 'ppo.critic_hidden=[128,64,64]'
dualcl-narrow: setup
	test -e $(NARROW_RUN) || test ! -d runs-kept/dualcl-narrow-paper-s0 || \
	  { mkdir -p runs && cp -r runs-kept/dualcl-narrow-paper-s0 runs/; }
	mkdir -p runs; if [ -f $(NARROW_RUN)/checkpoint.json ]; then \
	  nohup $(BIN)/dualcl train --resume $(NARROW_RUN) >> $(NARROW_RUN).log 2>&1 & \
	else \
	  nohup $(BIN)/dualcl train --config configs/dualcl-paper-world.yaml $(NARROW_NET) \
	    --run-dir $(NARROW_RUN) >> $(NARROW_RUN).log 2>&1 & \
	fi
	@echo "training $(NARROW_RUN) in the background; log: $(NARROW_RUN).log"

# The two stages of the runs from a distilled start (dualcl-posts and the ones after it): critic alone
# for 3.8 M frames (ppo.actor_lr_scale=0), then the actor at 0.25 x lr, fp32, lr 2e-4, in the background;
# resumed when the run folder has a checkpoint (copied from runs-kept/ where runs/ lacks it).
# $(1) run folder under runs/, $(2) the init_from start, $(3) the curriculum phase to start in.
define two_stage_train
	test -e $(1) || test ! -d runs-kept/$(notdir $(1)) || \
	  { mkdir -p runs && cp -r runs-kept/$(notdir $(1)) runs/; }
	mkdir -p runs; if [ -f $(1)/checkpoint.json ]; then \
	  nohup $(BIN)/dualcl train --resume $(1) >> $(1).log 2>&1 & \
	else \
	  nohup sh -c '$(BIN)/dualcl train --config configs/dualcl-paper-world.yaml --set init_from=$(2) \
	    --set curriculum.start_phase=$(3) --set ppo.lr=0.0002 --set auto_precision=false --set ppo.actor_lr_scale=0 \
	    --frames 3801088 --set final_eval_episodes=0 --run-dir $(1) && \
	    $(BIN)/dualcl train --resume $(1) --set ppo.actor_lr_scale=0.25 --frames 600000000 \
	    --set final_eval_episodes=1000' >> $(1).log 2>&1 & \
	fi
	@echo "training $(1) in the background; log: $(1).log"
endef

# DualCL with a demonstration (issue 9; not the paper's method): the shipped DualCL policy, which never
# learned to catch in the open arena, taught the scripted posts team's open-arena skill by DAgger
# (`dualcl distill`, dualcl/train/distill.py; its own actions stay the target where there are
# obstacles), then PPO on from phase 19 (d_c 0.198) at the DualCL run's last learning rate (2e-4), in
# fp32, the critic first learning alone for 29 updates (3.8 M frames, ppo.actor_lr_scale=0), then the
# actor at a quarter of the rate (without the two, the capture rate fell 0.92 -> 0.71 in 2.5 M frames;
# lab/dualcl.md, "DualCL with a demonstration"). The distilled start is kept in
# runs-kept/distill-posts-s0 (made here when missing, ~30-45 min on 2 cores); the run starts in the
# background or resumes (from runs-kept/ where runs/ lacks it); log runs/dualcl-posts-paper-s0.log.
POSTS_START := runs-kept/distill-posts-s0
POSTS_RUN := runs/dualcl-posts-paper-s0
dualcl-posts: setup
	test -f $(POSTS_START)/checkpoint.pt || $(BIN)/dualcl distill --source dualcl --out $(POSTS_START) \
	  --envs 1024 --rounds 8 --epochs 3 --threads 2
	$(call two_stage_train,$(POSTS_RUN),$(POSTS_START),19)

# The same, moved to the target phase by hand (issue 9; not the paper's method either): phase 19's judge
# (0.98 at d_c 0.198) is out of reach while the lone central tower, ~5 % of the tasks, is caught by no
# method here (lab/dualcl.md, "The lone central tower"), so this run starts from the shipped
# dualcl-posts checkpoint (phase 19 evaluations 0.90-0.93) at the target phase 20 (d_c 0.12) and
# trains there with the same two stages (critic alone for 3.8 M frames, then the actor at 0.25 x lr).
POSTS_TARGET_RUN := runs/dualcl-posts-target-paper-s0
dualcl-posts-target: setup
	$(call two_stage_train,$(POSTS_TARGET_RUN),docs/results/dualcl-posts-policy,20)

# Test layouts in these distillations: the kept starts distill-cage-s0, distill-assigned*-s0 and
# distill-lid-s0 played a quarter of each round in 1-Central Tower (a test scenario) with the cage
# teacher; `distill` now refuses that share, so a distillation rerun here plays the training
# distribution alone and labels the lone central tower only where it draws it (not the kept runs).
# DualCL with two demonstrations (issue 9; not the paper's method): the shipped dualcl-posts policy
# taught the scripted cage team's capture round a lone tall central tower too (`dualcl distill
# --central-teacher cage`, a quarter of each round's episodes in that layout; ~40 min on 2 cores, kept
# in runs-kept/distill-cage-s0), then PPO from phase 19 with dualcl-posts' two stages.
CAGE_START := runs-kept/distill-cage-s0
CAGE_RUN := runs/dualcl-cage-paper-s0
dualcl-cage: setup
	test -f $(CAGE_START)/checkpoint.pt || $(BIN)/dualcl distill --source docs/results/dualcl-posts-policy \
	  --central-teacher cage --out $(CAGE_START) --envs 1024 --rounds 8 --epochs 3 --threads 2
	$(call two_stage_train,$(CAGE_RUN),$(CAGE_START),19)

# DualCL with two demonstrations, the posts' roles kept stable (issue 9; not the paper's method): the
# dualcl-cage run (kept at 9.4 M frames) taught by DAgger from `posts-assigned` (the posts go to the three
# drones nearest them, the fourth chases: 0.97 in the open arena at d_c 0.198 where `posts` catches
# 0.89, AMD EPYC) and the cage round the lone central tower (runs-kept/distill-assigned-s0, ~31 min); then a
# second distillation from it in which dualcl-posts labels the layouts with obstacles and half the
# training tasks are played at the target's d_c 0.12 (the first had lost 5-Central Tower at the target;
# runs-kept/distill-assigned2-s0, ~25 min); then PPO from phase 19 with the same two stages.
ASSIGNED_FIRST := runs-kept/distill-assigned-s0
ASSIGNED_START := runs-kept/distill-assigned2-s0
ASSIGNED_RUN := runs/dualcl-assigned-paper-s0
dualcl-assigned: setup
	test -f $(ASSIGNED_FIRST)/checkpoint.pt || $(BIN)/dualcl distill --source runs-kept/dualcl-cage-paper-s0 \
	  --teacher posts-assigned --central-teacher cage --out $(ASSIGNED_FIRST) --envs 1024 --rounds 8 --epochs 3 --threads 2
	test -f $(ASSIGNED_START)/checkpoint.pt || $(BIN)/dualcl distill --source $(ASSIGNED_FIRST) \
	  --obstacle-source dualcl-posts --teacher posts-assigned --central-teacher cage --extra-catch-radius 0.12 \
	  --out $(ASSIGNED_START) --envs 1024 --rounds 6 --epochs 3 --threads 2
	$(call two_stage_train,$(ASSIGNED_RUN),$(ASSIGNED_START),19)

# DualCL with the lid (issue 9; not the paper's method): distill-assigned2-s0 (the shipped dualcl-assigned)
# taught by DAgger from the scripted `lid` team (three low posts near the wall, the fourth drone comes
# down on the evader from above: 1.00 in the open arena and 0.99 over a lone low central cylinder at
# d_c 0.198, AMD EPYC) in those two layouts, the cage round the lone tall central tower, its own mean
# action elsewhere, half the training tasks at d_c 0.12 (runs-kept/distill-lid-s0, ~30 min on 2 cores;
# made here from the kept start when missing); then PPO from phase 19 with the same two stages.
LID_START := runs-kept/distill-lid-s0
LID_RUN := runs/dualcl-lid-paper-s0
dualcl-lid: setup
	test -f $(LID_START)/checkpoint.pt || $(BIN)/dualcl distill --source $(ASSIGNED_START) --teacher lid \
	  --central-teacher cage --low-central-teacher lid --extra-catch-radius 0.12 --out $(LID_START) \
	  --envs 1024 --rounds 8 --epochs 3 --threads 2
	$(call two_stage_train,$(LID_RUN),$(LID_START),19)

# The arms of "DualCL learns by itself" (issue 37; not the paper's method where they add to it): each
# one change from the control, runs-kept/dualcl-paper-s0 in phase 19 at 617.5 M frames, with a 50 M-frame
# budget. `make arm-NAME` starts runs/arm-NAME-s0 from the control, or from its kept copy
# runs-kept/arm-NAME-s0, and trains it in the background (log runs/arm-NAME-s0.log); keep it with
# `make keep RUN=runs/arm-NAME-s0 TRAIN_CMD="make arm-NAME"`. Results: docs/results/arms/.
# (a) replays from the team's closest approach (the release's replay point)
# (b) judge by obstacle-count class, adaptive steps, a failing-class share of the fresh tasks
# (c) the release's evader law in the paper world (a warm start across that field: --switch-world)
# (d) the learnability-scored archive (PLR-style)
# `max_minutes=0`: the control's config stops at its 480 minutes, which it had spent.
ARM_BUDGET ?= 667480192
ARMS := a-closest b-by-class c-evader-law d-learnability
ARM_SET_a-closest := --set curriculum.replay_from=closest
ARM_SET_b-by-class := --set curriculum.judge_by_count=true --set curriculum.adaptive_after=2 \
  --set curriculum.failing_class_share=0.5
ARM_SET_c-evader-law := --set world.evader_law=release --switch-world
ARM_SET_d-learnability := --set curriculum.archive_score=learnability
$(addprefix arm-,$(ARMS)): arm-%: setup
	test -e runs/arm-$*-s0 || { mkdir -p runs && cp -r $$(test -d runs-kept/arm-$*-s0 && echo runs-kept/arm-$*-s0 \
	  || echo runs-kept/dualcl-paper-s0) runs/arm-$*-s0; }
	nohup $(BIN)/dualcl train --resume runs/arm-$*-s0 $(ARM_SET_$*) --set max_minutes=0 \
	  --frames $(ARM_BUDGET) >> runs/arm-$*-s0.log 2>&1 &
	@echo "training runs/arm-$*-s0 in the background; log: runs/arm-$*-s0.log"

# (f) from scratch: the release's order (d_c down at v_e 1.3, then v_e up) and its team distance reward
# before the target row (lab/configs/arm-f-release-order.yaml), compared with the control at equal
# frames (its eval.csv and curriculum.csv). Started fresh, resumed from runs/ or the kept copy.
ARM_F_RUN := runs/arm-f-release-order-s0
arm-f-release-order: setup
	test -e $(ARM_F_RUN) || { test -d runs-kept/arm-f-release-order-s0 && mkdir -p runs && \
	  cp -r runs-kept/arm-f-release-order-s0 $(ARM_F_RUN); } || true
	if test -e $(ARM_F_RUN)/checkpoint.pt; then \
	  nohup $(BIN)/dualcl train --resume $(ARM_F_RUN) >> $(ARM_F_RUN).log 2>&1 & \
	else mkdir -p runs && nohup $(BIN)/dualcl train --config lab/configs/arm-f-release-order.yaml \
	  --run-dir $(ARM_F_RUN) >> $(ARM_F_RUN).log 2>&1 & fi
	@echo "training $(ARM_F_RUN) in the background; log: $(ARM_F_RUN).log"
