# Two commands for a newcomer:  make demo  (set up, run the main job)  and  make test.
VENV ?= .venv
PY := $(VENV)/bin/python
RNNPLAN := $(VENV)/bin/rnnplan
STAMP := $(VENV)/.installed

.PHONY: setup demo test bench networks clean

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

networks: setup
	$(PY) networks/build.py

clean:
	rm -rf $(VENV) runs/demo
