# The README's two commands are `make serve` and `make test`; each creates the virtual
# environment from this repo's files first (only when pyproject.toml changed).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: serve test lint format bench install clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[dev]"
	touch $@

install: $(BIN)/.installed

serve: $(BIN)/.installed
	$(BIN)/drift serve

test: $(BIN)/.installed
	scripts/run-tests.sh

lint: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(BIN)/.installed
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(BIN)/.installed
	$(BIN)/python -m bench.run --docs docs

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache drift.db test-output
