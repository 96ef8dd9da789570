# Set-up and entry points. Both `make test` and `make demo` create .venv on a
# fresh machine and install what they need.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test test-slow demo lint install clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	# torch first, pinned: an unpinned torch pulls a CUDA build of several GB.
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e '.[robots,test,bench]'
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .

# The suite without the end-to-end tests marked slow (target: < 15 min on 2 cores), in two
# pytest-xdist workers, one test file each at a time (a file's module fixtures and jitted
# programs stay in one process; JAX compiles on one core, so two workers use both).
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest tests -m "not slow" -n 2 --dist loadfile --durations=25

# The end-to-end tests marked slow (CI runs them after `make test`), two workers as above.
test-slow: $(STAMP)
	$(BIN)/python -m pytest tests -m slow -n 2 --dist loadfile --durations=25

# 1024 chains x 600 steps on box_3f_rotate: feasible, about 1.5 minutes on 2 cores after
# installation (the scene's own default, 1024 x 550, is
# `jaxdex plan configs/scenes/box_3f_rotate.toml`).
demo: $(STAMP)
	$(BIN)/jaxdex plan configs/scenes/box_3f_rotate.toml --chains 1024 --steps 600 --chunk 50 \
		--out runs/demo --force

clean:
	rm -rf $(VENV) build *.egg-info
