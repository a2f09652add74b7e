# Two commands do all the set-up on a fresh machine with Python 3.11 and pip:
#   make train  install, then train an experiment of tables 4.1-4.3 (EXPERIMENT=exp6)
#   make test   install, then run the test suite (make smoke: its fast tier)
# and `make demo` renders an episode of the open-loop trot to demo/trot.gif.
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
EXPERIMENT ?= exp6
# The suite is CPU-bound: two pytest-xdist workers keep 2 cores busy (7.8-10.6 min instead of
# 17.6 serially, BENCHMARKS.md). Each test module runs whole on one worker, its fixtures once.
TEST_WORKERS ?= 2
PYTEST := $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadscope

.PHONY: train demo test smoke lint benchmark clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[train,jax,dev]'
	touch $@

train: $(BIN)/.installed
	$(BIN)/drs run experiments/thesis.yaml --only $(EXPERIMENT)

demo: $(BIN)/.installed
	$(BIN)/drs render open-loop --terrain flat --max-steps 250 --every 2 --out demo/trot.gif

# pytest exits 5 when it collects no tests; that is not a failure here.
test: $(BIN)/.installed
	$(PYTEST); status=$$?; if [ $$status -eq 5 ]; then exit 0; else exit $$status; fi

# The fast tier (under 90 s on 2 cores): the tests marked smoke.
smoke: $(BIN)/.installed
	$(PYTEST) -m smoke; status=$$?; if [ $$status -eq 5 ]; then exit 0; else exit $$status; fi

lint: $(BIN)/.installed
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

benchmark: $(BIN)/.installed
	$(BIN)/python benchmarks/env_speed.py
	$(BIN)/python benchmarks/train_speed.py

clean:
	rm -rf $(VENV) demo .pytest_cache
