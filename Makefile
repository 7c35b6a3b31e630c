# `make test` builds .venv from nothing (Python >= 3.10), installs the package with every
# extra, and runs the test suite; `make test-fast` skips the tests marked slow. TORCH_SPEC pins the CPU build of torch on this machine;
# elsewhere override it, e.g. `make test TORCH_SPEC=torch`.
PYTHON ?= python3
VENV ?= .venv
TORCH_SPEC ?= torch==2.13.0
PYTEST_ARGS ?= -n 2
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test test-fast lint format demo studio clean

$(STAMP): setup.cfg setup.py pyproject.toml sb3_selfreflect/selfreflect_ac/_policy_step.cpp
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet "$(TORCH_SPEC)"
	$(BIN)/python -m pip install --quiet -e ".[zoo,robot,bench,cluster,test,lint]"
	touch $@

install: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest $(PYTEST_ARGS)

test-fast: $(STAMP)
	$(BIN)/python -m pytest $(PYTEST_ARGS) -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

format: $(STAMP)
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache

demo: $(STAMP)
	$(BIN)/python scripts/reproduce_paper.py --seed 0 --out runs/paper --json runs/paper/seed_0.json

# The car studio on http://127.0.0.1:8050/ (draw maps; add MODEL=logs/a2c/SonarCar-v0_1/SonarCar-v0.zip to drive one).
studio: $(STAMP)
	$(BIN)/sb3-selfreflect car-studio --map $(or $(MAP),car_map.png) $(if $(MODEL),--model $(MODEL))
