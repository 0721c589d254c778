# Two commands for a newcomer:  make demo  (set up, run the main job)  and  make test.
VENV ?= .venv
PY := $(VENV)/bin/python
RNNPLAN := $(VENV)/bin/rnnplan
STAMP := $(VENV)/.installed

.PHONY: setup demo test bench networks model clean

setup: $(STAMP)

# torch first and pinned: the CPU wheel of 2.13.0; an unpinned torch would pull a CUDA build.
$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

demo: setup
	$(RNNPLAN) evaluate --suite paper --planners rnn --out runs/demo --overwrite

test: setup
	$(PY) -m pytest -q tests

bench: setup
	$(RNNPLAN) bench

# The shipped model, from scratch (~75 min on 2 CPU cores): the default preset, then two
# fine-tuning stages on the closed-loop unroll loss and a third that adds junction-like
# turns to the synthetic roads (README "Training").
UNROLL := --preset default --train.unroll_steps 4 --train.unroll_dt 0.5 --train.epochs 20 \
	--train.batch_size 256 --train.lr 3e-4 --train.threads 1 --train.seed
model: setup
	$(RNNPLAN) train --preset default --name train_default
	$(RNNPLAN) train $(UNROLL) 11 --name train_unroll1 --train.init runs/train_default/model.pt
	$(RNNPLAN) train $(UNROLL) 13 --name train_unroll2 --train.init runs/train_unroll1/model.pt
	$(RNNPLAN) train $(UNROLL) 17 --name train_turns --train.init runs/train_unroll2/model.pt --synthetic.p_turn 0.25
	cp runs/train_turns/model.pt planner/models/default.pt

networks: setup
	$(PY) networks/build.py

clean:
	rm -rf $(VENV) runs/demo
