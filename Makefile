# Two commands for a newcomer:  make demo  (set up, run the main job)  and  make test.
VENV ?= .venv
PY := $(VENV)/bin/python
RNNPLAN := $(VENV)/bin/rnnplan
STAMP := $(VENV)/.installed

TEST_STAMP := $(VENV)/.installed-test

.PHONY: setup compile demo test bench networks model clean

setup: $(STAMP)

# torch first and pinned: the CPU wheel of 2.13.0; an unpinned torch would pull a CUDA build.
# The demo needs the runtime only; the test extras (pytest, hypothesis, Ray, gymnasium, onnxruntime) come
# with make test. The two long installs are not -q, so their downloads show progress.
$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install --progress-bar on torch==2.13.0
	$(PY) -m pip install --progress-bar on -e .
	touch $(STAMP)

$(TEST_STAMP): $(STAMP) pyproject.toml
	$(PY) -m pip install -q -e '.[test]'
	touch $(TEST_STAMP)

# Optional: the default planner's whole batch-1 step and the network's batch-1 plan compiled ahead of
# time (AOTInductor; tens of minutes once on 2 cores, cached in ~/.cache/rnnplan, keyed by the weights).
# Without it everything runs on TorchScript: the same choices to float rounding, slower.
compile: setup
	$(RNNPLAN) compile || echo "compile failed: plans keep running on TorchScript (see above)"

# The paper's eight scenarios in closed loop with the default planner and the network alone
# (2 min 26 s here on a fresh clone with empty compile caches, the install included with a warm pip
# download cache; uses the compiled libraries where make compile built them).
demo: setup
	$(RNNPLAN) evaluate --suite paper --planners default,rnn --out runs/demo --overwrite

# two processes, one file each at a time (a file's module fixtures are built once): 8 min 19 s here
# for the 500 tests on a quiet machine, against 16 min in one
test: $(TEST_STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile tests

bench: compile
	$(RNNPLAN) bench

# The shipped model, from scratch (~3.7 h on 2 CPU cores): the default preset (the feedback
# recurrence, 60 epochs), then four fine-tuning stages on the closed-loop unroll loss with
# parked-car distractors; the last three fade objects in over the range's outer 30 m, the
# fourth unrolls 8 re-plans of 0.25 s, the fifth 10 re-plans at the loop's own 0.1 s, the sixth adds scenes whose
# vehicles all stand outside the target lane (README "Training").
# --train.compile false: the first four stages were trained eagerly, and this keeps each resolved config
# equal to its stage's in docs/feedback/ (the fifth was trained compiled). Not the same bits since stop 19 (the eager cost's gradient now rounds
# differently, ~4e-8 relative); drop it for a ~2x faster run (compiled recurrence and cost).
EAGER := --train.compile false
DIS := --synthetic.p_distractors 0.5 --synthetic.distractor_behind 90 --synthetic.distractor_far 100
STAGE := $(EAGER) --train.unroll_steps 4 --train.epochs 10 --train.batch_size 256 --train.lr 3e-4 --train.threads 2 $(DIS)
# stops 31-38 (README "Training"): lane-relative object inputs, the joint open-loop + unroll stage, close
# vehicles, flat boundary and collision weights, rho 400, edge starts, blocked-lane starts (stop 38); then the reverse gear, grown without training
W := --planner.model.obj_embed 128 --planner.model.object_lane true --planner.model.object_fade 30 $(DIS) \
	--synthetic.p_clear_target 0.4 --train.compile true
JOINT := --train.unroll_steps 10 --train.unroll_dt 0.1 --train.unroll_batch 128 --train.batch_size 512 \
	--train.lr 2e-4 --train.lr_min 1e-5 --train.threads 2
CLOSE := --synthetic.p_close 0.2
FLAT := --planner.cost.boundary_weighting flat --planner.cost.collision_weighting flat
model: setup
	$(RNNPLAN) train --preset default $(EAGER) --name train_fb
	$(RNNPLAN) train $(STAGE) --train.unroll_dt 0.5 --train.seed 11 --name train_fb_dis \
		--train.init runs/train_fb/model.pt
	$(RNNPLAN) train $(STAGE) --train.unroll_dt 0.25 --train.seed 13 --planner.model.object_fade 30 \
		--name train_fb_fade_u --train.init runs/train_fb_dis/model.pt
	$(RNNPLAN) train $(EAGER) --train.unroll_steps 8 --train.unroll_dt 0.25 --train.epochs 6 --train.batch_size 128 \
		--train.lr 2e-4 --train.threads 1 --train.seed 17 $(DIS) --planner.model.object_fade 30 \
		--name train_fb_k8 --train.init runs/train_fb_fade_u/model.pt
	$(RNNPLAN) train --train.unroll_steps 10 --train.unroll_dt 0.1 --train.epochs 6 --train.batch_size 128 \
		--train.lr 1e-4 --train.lr_min 1e-5 --train.threads 2 --train.seed 29 $(DIS) --planner.model.object_fade 30 \
		--name train_fb_dt01 --train.init runs/train_fb_k8/model.pt
	$(RNNPLAN) train --train.unroll_steps 10 --train.unroll_dt 0.1 --train.epochs 6 --train.batch_size 128 \
		--train.lr 2e-4 --train.lr_min 1e-5 --train.threads 2 --train.seed 43 $(DIS) --planner.model.object_fade 30 \
		--synthetic.p_clear_target 0.4 --name s24_clear --train.init runs/train_fb_dt01/model.pt
	$(RNNPLAN) train --train.epochs 8 --train.lr 3e-4 --train.lr_min 1e-5 --train.seed 137 $(W) \
		--name s31_olane8 --train.init runs/s24_clear/model.pt
	$(RNNPLAN) train $(JOINT) $(W) --train.epochs 6 --train.seed 151 --name s31_olane8_j --train.init runs/s31_olane8/model.pt
	$(RNNPLAN) train $(JOINT) $(W) $(CLOSE) --train.epochs 4 --train.seed 161 --name s32_close_j \
		--train.init runs/s31_olane8_j/model.pt
	$(RNNPLAN) train $(JOINT) $(W) $(CLOSE) --train.epochs 6 --train.seed 171 --planner.cost.boundary_weighting flat \
		--name s32_flat_j --train.init runs/s32_close_j/model.pt
	$(RNNPLAN) train $(JOINT) $(W) $(CLOSE) --train.epochs 6 --train.seed 173 $(FLAT) --name s32_flat2_j \
		--train.init runs/s32_flat_j/model.pt
	$(RNNPLAN) train $(JOINT) $(W) $(CLOSE) --train.epochs 6 --train.seed 191 $(FLAT) --planner.cost.rho 400 \
		--name s33_rho --train.init runs/s32_flat2_j/model.pt
	$(RNNPLAN) train $(JOINT) $(W) $(CLOSE) --train.epochs 6 --train.seed 193 $(FLAT) --planner.cost.rho 400 \
		--synthetic.p_edge 0.15 --name s33_edge --train.init runs/s33_rho/model.pt
	$(RNNPLAN) train $(JOINT) $(W) $(CLOSE) --train.epochs 6 --train.seed 211 $(FLAT) --planner.cost.rho 400 \
		--synthetic.p_edge 0.15 --synthetic.p_block 0.3 --name s38_blk0 --train.init runs/s33_edge/model.pt
	$(RNNPLAN) grow --checkpoint runs/s38_blk0/model.pt --out planner/models/default.pt --overwrite \
		--planner.model.hypotheses 2 --planner.model.reverse_hypotheses 1 --planner.model.hypothesis_spread 0

networks: setup
	$(PY) networks/build.py

clean:
	rm -rf $(VENV) runs/demo
