# zenav: two commands on a fresh machine (each sets up .venv on first use).
#   make train   -- the main job: `zenav train` with its embedded defaults
#   make test    -- the whole test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: train test bench venv clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# torch first and pinned to the version the project is tested with; on the development machines
	# 2.13.0 resolves to a CPU build, while an unpinned torch would pull a CUDA build of several GB
	$(BIN)/pip install --quiet "torch==2.13.0"
	$(BIN)/pip install --quiet -e ".[dev]"
	touch $(STAMP)

venv: $(STAMP)

train: $(STAMP)
	$(BIN)/zenav train $(ARGS)

test: $(STAMP)
	$(BIN)/python -m pytest -q $(ARGS)

bench: $(STAMP)
	$(BIN)/zenav bench sim
	$(BIN)/zenav bench policy
	$(BIN)/zenav bench learner

clean:
	rm -rf $(VENV) runs
