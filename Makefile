# Two commands matter on a fresh machine: `make run` and `make test` (both set up .venv/ first).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
# torch 2.13.0: on this project's machines pip takes the CPU wheel from local disk (find-links);
# elsewhere plain PyPI serves the CUDA build for Linux. Override e.g. TORCH="torch==2.13.0+cpu".
TORCH  ?= torch==2.13.0
STAMP  := $(VENV)/.installed
# Optional extras the test suite exercises (see pyproject.toml); `fly` (cflib, motioncapture) is left
# out: its tests run against a fake of cflib, and cflib pins an older `packaging`.
EXTRAS ?= test,deploy,adapters,wandb,replay,sweep

.PHONY: arm-a-closest setup run test test-fast bench results-dualcl results-comparison keep ship resume clean mappo-intrinsic-legs \
  dualcl-narrow dualcl-posts dualcl-posts-target dualcl-cage dualcl-assigned dualcl-lid

$(STAMP): pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --disable-pip-version-check "$(TORCH)"
	$(BIN)/pip install -q --disable-pip-version-check -e '.[$(EXTRAS)]'
	touch $(STAMP)

# setup needs no root: Debian's chromium + chromium-driver (the `browser` tests) are not installed here
# (.ci/run installs them); without them those tests skip, and setup says so in one line
setup: $(STAMP)
	@command -v chromium >/dev/null && command -v chromedriver >/dev/null || \
	  echo "note: the browser tests skip: apt-get install chromium chromium-driver to run them"

# The main job on a small default: one episode of 3-Central Tower played by the DualCL run at the
# target phase (`--policy dualcl-lid`, package data; trained with scripted demonstrations distilled in;
# the paper's method alone, phase 19: `--policy dualcl`) in the world it trained in (seed 1: caught
# at step 164, 2.6 s; seed 0 spawns a drone beside the evader, a 2-step capture that shows nothing),
# capture metrics printed, PNG + GIF (top and side view, 800 x 480, to 1 s after the capture) written
# to runs/demo/. The scripted baseline: `--policy apf`.
run: setup
	$(BIN)/dualcl render --scenario 3-central-tower --policy dualcl-lid --seed 1 --out runs/demo

# the whole suite (markers: slow, realtime, browser; pyproject.toml); the README's and CI's test command
test: setup
	$(BIN)/pytest -q

# the suite without the `slow` tests (training, long evaluations, compile, CLI subprocesses; under
# 3 min on 2 cores): for development, between edits; `make test` before a commit
test-fast: setup
	$(BIN)/pytest -q -m "not slow"

bench: setup
	$(BIN)/dualcl bench sim --envs 256 1024 4096 --compile --json runs/bench/sim.json

# Every DualCL result of issue 9 from a trained run (RUN=...; ~1-2 h on a 2-core CPU): Table I with the
# heuristics and both the sampled and the mean-action policy (Empty included), Fig. 5 by obstacle
# count, the two Fig. 4 sweeps with the learned lines, Fig. 6's behaviour measures against APF.
# --compile: the env step compiled (same statistics as eager, not the same episodes; README).
# RUN: the DualCL run (configs/dualcl-paper-world.yaml, seed 0; the first lineage, runs/dualcl-s0 and its
# continuations in the release world, parked drones and was lost with its machine; lab/dualcl.md).
# PROFILE: the world it trained in; every row is evaluated there.
RUN ?= runs/dualcl-paper-s0
PROFILE ?= paper
RESULTS ?= docs/results/dualcl-results
results-dualcl: setup
	$(BIN)/dualcl experiment table --methods angelani janosov apf $(RUN) $(RUN):mean --out $(RESULTS) --compile --profile $(PROFILE)
	$(BIN)/dualcl experiment obstacles --methods $(RUN) $(RUN):mean --out $(RESULTS) --compile --profile $(PROFILE)
	$(BIN)/dualcl experiment sweep-radius --methods angelani janosov apf $(RUN) --out $(RESULTS) --compile --profile $(PROFILE)
	$(BIN)/dualcl experiment sweep-speed --methods angelani janosov apf $(RUN) --out $(RESULTS) --compile --profile $(PROFILE)
	$(BIN)/dualcl behaviour --policy apf --episodes 1000 --label apf --profile $(PROFILE) --out $(RESULTS)
	$(BIN)/dualcl behaviour --policy $(RUN) --episodes 1000 --label dualcl --profile $(PROFILE) --out $(RESULTS) \
	  --compare $(RESULTS)/behaviour-apf.json

# A session's checkout may be fresh (runs/ is not committed): `make keep` copies RUN's resumable state
# (verified checkpoint, CSVs, config; not tb/ or phases/) to runs-kept/, which is committed; `make resume`
# continues RUN in the background (log: RUN.log), from its kept copy where RUN is missing.
# `make ship` copies the kept run to the shipped policy's folder (`--policy dualcl`); both READMEs are
# written from the folders' own files (dualcl.train.keep.describe_run).
KEPT ?= runs-kept/$(notdir $(RUN))
SHIPPED ?= docs/results/dualcl-policy
TRAIN_CMD ?= dualcl train --config configs/dualcl-paper-world.yaml --run-dir $(RUN)
keep: setup
	$(BIN)/dualcl keep $(RUN) $(KEPT) --readme-command "$(TRAIN_CMD)"

# ... and writes its actor as package data (dualcl/policies/shipped/NAME: actor.safetensors +
# policy.json with the weights' SHA-256), which is what `--policy NAME` plays after `pip install`.
SHIPPED_NAME ?= dualcl
ship: setup
	$(BIN)/dualcl keep $(KEPT) $(SHIPPED) --readme-command "$(TRAIN_CMD)"
	$(BIN)/dualcl export $(SHIPPED) --actor-only --force --out dualcl/policies/shipped/$(SHIPPED_NAME) \
	  --source-name $(SHIPPED)

resume: setup
	test -d $(RUN) || { mkdir -p $(dir $(RUN)) && cp -r $(KEPT) $(RUN); }
	nohup $(BIN)/dualcl train --resume $(RUN) >> $(RUN).log 2>&1 &
	@echo "resumed $(RUN) in the background; log: $(RUN).log"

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

# The arms of "DualCL learns by itself" (not the paper's method where they add to it; each one change
# from the control, runs-kept/dualcl-paper-s0 in phase 19 at 617.5 M frames, a 50 M-frame budget):
# arm (a), replays from the team's closest approach (curriculum.replay_from=closest, the release's).
# Starts from the control or resumes runs-kept/arm-a-closest-s0 (its kept copy) in the background;
# log runs/arm-a-closest-s0.log; `make keep RUN=runs/arm-a-closest-s0 TRAIN_CMD="..."` keeps it.
ARM_A := runs/arm-a-closest-s0
ARM_BUDGET ?= 667480192
arm-a-closest: setup
	test -e $(ARM_A) || { mkdir -p runs && cp -r $$(test -d runs-kept/arm-a-closest-s0 && echo runs-kept/arm-a-closest-s0 \
	  || echo runs-kept/dualcl-paper-s0) $(ARM_A); }
	nohup $(BIN)/dualcl train --resume $(ARM_A) --set curriculum.replay_from=closest --set max_minutes=0 \
	  --frames $(ARM_BUDGET) >> $(ARM_A).log 2>&1 &
	@echo "training $(ARM_A) in the background; log: $(ARM_A).log"

# Issue 10's tables and figures once the baselines above are trained: Table I with every method,
# Fig. 5 (capture by obstacle count, the four learners), the Fig. 4 sweeps with the learned lines,
# and the four learning curves (capture at the target against frames) on one plot.
COMPARE ?= docs/results/comparison
# by name: the kept baselines (runs-kept/, dualcl.policies.registry.BASELINE_POLICIES) and the shipped
# DualCL policy (docs/results/dualcl-policy), i.e. what is committed, not a session's runs/
LEARNERS := mappo-target mappo-external mappo-intrinsic dualcl
# EVAL_ARGS: extra evaluation flags, e.g. a smoke run: make results-comparison COMPARE=/tmp/cmp
# EVAL_ARGS="--episodes 4 --seeds 0" (the default is the paper's 3 seeds x 1000 episodes)
EVAL_ARGS ?=
results-comparison: setup
	$(BIN)/dualcl experiment table --methods angelani janosov apf dacoop mappo-intrinsic dualcl \
	  --out $(COMPARE) --compile --profile paper $(EVAL_ARGS)
	$(BIN)/dualcl experiment obstacles --methods $(LEARNERS) --out $(COMPARE) --compile --profile paper $(EVAL_ARGS)
	$(BIN)/dualcl experiment sweep-radius --methods angelani janosov apf dacoop $(LEARNERS) \
	  --out $(COMPARE) --compile --profile paper $(EVAL_ARGS)
	$(BIN)/dualcl experiment sweep-speed --methods angelani janosov apf dacoop $(LEARNERS) \
	  --out $(COMPARE) --compile --profile paper $(EVAL_ARGS)
	# the floor: a team that holds its spawn (`hover`), whose captures are the spawns' (still-team/)
	for what in table obstacles sweep-radius sweep-speed; do $(BIN)/dualcl experiment $$what --methods hover \
	  --out $(COMPARE)/still-team --compile --profile paper $(EVAL_ARGS) || exit 1; done
	$(BIN)/python -m dualcl.train.curves --run "MAPPO=runs-kept/mappo-target-paper-s0" \
	  --run "MAPPO+External=runs-kept/mappo-external-paper-s0" --run "MAPPO+Intrinsic=runs-kept/mappo-intrinsic-paper-s0" \
	  --run "DualCL=docs/results/dualcl-policy" --out $(COMPARE)/learning-curves.png
	test "$(COMPARE)" != docs/results/comparison || $(BIN)/python docs/results/comparison/summary.py

clean:
	rm -rf $(VENV) runs .pytest_cache
