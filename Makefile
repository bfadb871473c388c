# Two commands on a fresh machine: `make demo` and `make test`. Both set up .venv first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Small matrices everywhere: a threaded BLAS only adds hand-off overhead (see latctl/cli.py).
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: setup demo test test-fast lint mutation clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,bench,cars]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/latctl demo --trajectory T1 --controller nlmpc-3

# Two passes (issue #18: the suite's wall time): the tests not marked realtime in TEST_WORKERS processes
# (pytest-xdist; --dist loadfile keeps each module, so its module fixtures and tests/support's cached drives,
# in one process), then the realtime ones alone: on the wall clock, beside a second worker's CPU load their
# 100 ms CAN timeouts fired. Both passes run; the status is the first failing one's.
TEST_WORKERS ?= 2
test: $(STAMP)
	@rc=0; \
	echo "== make test 1/2: not realtime, $(TEST_WORKERS) processes =="; \
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m "not socketcan and not realtime" \
	  --durations=25 || rc=$$?; \
	echo "== make test 2/2: realtime, alone =="; \
	$(BIN)/python -m pytest -q -m "realtime and not socketcan" --durations=25 || { s=$$?; [ $$rc -ne 0 ] || rc=$$s; }; \
	exit $$rc

# Without the long closed-loop and real-time tests (marker `slow`, each > ~5 s): a few minutes.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow and not socketcan"

# Style, types ([tool.mypy] in pyproject.toml) and dead code (false positives, each with its reason,
# in .vulture_whitelist.py; tests count as users: a counter only a test reads is observable state).
VULTURE_PATHS := controllers reference vehicle_io sim latctl tools tests .vulture_whitelist.py
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/vulture $(VULTURE_PATHS) --min-confidence 60

# Mutation testing of the safety-critical modules against their fast unit tests (issue #17; minutes each).
mutation: $(STAMP)
	MUTATION_K="not cli" tools/mutation.sh vehicle_io/safety_gate.py tests/vehicle_io/test_safety_gate.py tests/vehicle_io/test_safety_gate_property.py
	MUTATION_K="not cli" tools/mutation.sh vehicle_io/engage.py tests/vehicle_io/test_engage.py
	tools/mutation.sh vehicle_io/monitors.py tests/vehicle_io/test_monitors.py

clean:
	rm -rf $(VENV) build *.egg-info
