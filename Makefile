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
# time (AOTInductor; 7 min 32 s once here alone, cached in ~/.cache/rnnplan, keyed by the weights and config).
# Without it everything runs on TorchScript, slower; float rounding tips a few marginal choices (198 of
# 200 held-out episodes end alike, README "Closed loop").
compile: setup
	$(RNNPLAN) compile || echo "compile failed: plans keep running on TorchScript (see above)"

# The paper's eight scenarios in closed loop with the default planner and the network alone
# (2 min 26 s here on a fresh clone with empty compile caches, the install included with a warm pip
# download cache; uses the compiled libraries where make compile built them).
demo: setup
	$(RNNPLAN) evaluate --suite paper --planners default,rnn --out runs/demo --overwrite

# two processes, one file each at a time (a file's module fixtures are built once): 7 min 31 s here
# for the 495 tests on a quiet machine (a clean clone), against 16 min in one
test: $(TEST_STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile tests

bench: compile
	$(RNNPLAN) bench

# The shipped model, from scratch: one run of the default preset (40 epochs, the reverse gear added
# after the last; 38 min here), copied over planner/models/default.pt. A killed run resumes from its
# last checkpoint when this is run again. The same bits every time (seeded, deterministic here).
model: setup
	if [ -f runs/model/checkpoints/last.pt ]; then $(RNNPLAN) train --name model --resume; \
	else $(RNNPLAN) train --preset default --name model; fi
	cp runs/model/model.pt planner/models/default.pt

networks: setup
	$(PY) networks/build.py

clean:
	rm -rf $(VENV) runs/demo
