# Two commands for a newcomer:  make demo  (set up, run the main job)  and  make test.
VENV ?= .venv
PY := $(VENV)/bin/python
RNNPLAN := $(VENV)/bin/rnnplan
STAMP := $(VENV)/.installed

.PHONY: setup compile demo test bench networks model clean

setup: $(STAMP)

# torch first and pinned: the CPU wheel of 2.13.0; an unpinned torch would pull a CUDA build.
$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

# The shipped model's batch-1 plan compiled ahead of time (~4 min once; cached in
# ~/.cache/rnnplan, keyed by the weights): the closed loop's planner then runs as one C++
# call. Without it, plans run on TorchScript (same results to float rounding, slower).
compile: setup
	$(RNNPLAN) compile || echo "compile failed: plans run on TorchScript"

demo: compile
	$(RNNPLAN) evaluate --suite paper --planners rnn --out runs/demo --overwrite

test: setup
	$(PY) -m pytest -q tests

bench: compile
	$(RNNPLAN) bench

# The shipped model, from scratch (~2.7 h on 2 CPU cores): the default preset (the feedback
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
	cp runs/s24_clear/model.pt planner/models/default.pt

networks: setup
	$(PY) networks/build.py

clean:
	rm -rf $(VENV) runs/demo
