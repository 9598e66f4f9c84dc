# The two commands: `make run` and `make test`. Each builds .venv from nothing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint unit venv system-deps clean figures figures-quick

system-deps:
	@bash scripts/install-system-deps.sh

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	@$(BIN)/python -m pip install -q --upgrade pip
	@$(BIN)/python -m pip install -q -e '.[dev]'
	@$(BIN)/python -m pip install -q --no-deps openapi-python-client==0.29.1  # see pyproject.toml
	@touch $(STAMP)

venv: system-deps $(STAMP)

run: venv
	$(BIN)/pushpick up

SRC := server control_worker perception_worker web sim tests

lint: venv
	$(BIN)/ruff format --check $(SRC)
	$(BIN)/ruff check $(SRC)
	$(BIN)/mypy

# Two workers; tests/conftest.py groups the tests and orders the groups.
PYTEST_XDIST ?= -n 2 --dist loadgroup

unit: venv
	$(BIN)/python -m pytest -q $(PYTEST_XDIST) tests

test: lint unit

# The figures the README quotes (docs/results/results.md); --quick is the pre-change check.
figures: venv
	$(BIN)/pushpick report --readme README.md --docs docs

figures-quick: venv
	$(BIN)/pushpick report --quick --out out/results-quick

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
