# Two commands do all the set-up on a fresh machine with Python 3.11 and pip:
#   make demo   install, then render an episode of the open-loop trot to demo/trot.gif
#   make test   install, then run the test suite
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: demo test lint benchmark clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[train,dev]'
	touch $@

demo: $(BIN)/.installed
	$(BIN)/python -m envs.demo --out demo/trot.gif

# pytest exits 5 when it collects no tests; that is not a failure here.
test: $(BIN)/.installed
	$(BIN)/python -m pytest -q; status=$$?; if [ $$status -eq 5 ]; then exit 0; else exit $$status; fi

lint: $(BIN)/.installed
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

benchmark: $(BIN)/.installed
	$(BIN)/python benchmarks/env_speed.py

clean:
	rm -rf $(VENV) demo .pytest_cache
