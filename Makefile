# Two commands on a fresh machine: `make demo` and `make test`. Both set up .venv first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Small matrices everywhere: a threaded BLAS only adds hand-off overhead (see latctl/cli.py).
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: setup demo test lint mutation clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,bench]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/latctl demo --trajectory T1 --controller nlmpc-3

test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not socketcan"

lint: $(STAMP)
	$(BIN)/ruff check .

# Mutation testing of the safety-critical modules against their fast unit tests (issue #17; minutes each).
mutation: $(STAMP)
	MUTATION_K="not cli" tools/mutation.sh vehicle_io/safety_gate.py tests/vehicle_io/test_safety_gate.py tests/vehicle_io/test_safety_gate_property.py
	MUTATION_K="not cli" tools/mutation.sh vehicle_io/engage.py tests/vehicle_io/test_engage.py
	tools/mutation.sh vehicle_io/monitors.py tests/vehicle_io/test_monitors.py

clean:
	rm -rf $(VENV) build *.egg-info
