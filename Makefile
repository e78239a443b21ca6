# Two commands do everything on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TORCH ?= torch==2.13.0
# the suite runs on every core (pytest-xdist), a test file per worker: files share module fixtures; the slowest
# tests are listed at the end, so a slow CI machine's log says where its time went
PYTEST_ARGS ?= -n auto --dist loadfile --durations=25
# one BLAS/OpenMP thread per process: xdist already puts a worker on every core
THREADS := OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1

.PHONY: demo test lint bench clean install docs

# Install steps say what they do and pip shows its progress (a first install downloads ~1 GB and takes minutes);
# PIP_PROGRESS=-q makes them quiet again.
PIP_PROGRESS ?= --progress-bar on

$(BIN)/python:
	@echo "[install 1/3] virtual environment in $(VENV) (then pip upgraded)"
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install $(PIP_PROGRESS) --upgrade pip

# torch goes in first, pinned, so that nothing pulls a multi-GB CUDA build.
$(STAMP): $(BIN)/python pyproject.toml
	@echo "[install 2/3] $(TORCH) (the largest download: a few minutes on a first install)"
	$(BIN)/python -m pip install $(PIP_PROGRESS) "$(TORCH)"
	@echo "[install 3/3] mpc-bridge and its extras rl, dev, cluster, mujoco, bench, docs"
	$(BIN)/python -m pip install $(PIP_PROGRESS) -e ".[rl,dev,cluster,mujoco,bench,docs]"
	touch $(STAMP)
	@echo "[install] done: $(VENV) is ready"

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/mpc-bridge demo --out runs/demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(THREADS) $(BIN)/python -m pytest -q -p no:cacheprovider $(PYTEST_ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .

# the documentation site into docs/_build/html: warnings are errors, references nitpicky (docs/conf.py); the
# notebooks are rendered with their stored outputs, never executed here (the test suite executes them)
docs: $(STAMP)
	$(THREADS) MPLBACKEND=Agg $(BIN)/python -m sphinx -b html -j auto -W --keep-going -q docs docs/_build/html

bench: $(STAMP)
	$(BIN)/python benchmarks/mpc_solvers.py

clean:
	rm -rf $(VENV) runs .pytest_cache docs/_build
