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

# Two pytest runs at once (issue #18: the suite's wall time). The tests marked realtime (on the wall clock:
# real-time drives, elapsed-time bounds; mostly waiting) run here at normal priority, one at a time: beside
# a second worker at the same priority their 100 ms CAN timeouts fired. The others run beside them in
# TEST_WORKERS processes (pytest-xdist; --dist loadfile keeps each module, so its module fixtures and
# tests/support's cached drives, in one process) at idle priority (SCHED_IDLE, `nice -n 19` without chrt):
# they get the CPU the realtime tests leave, and a realtime thread that wakes takes it back at once. Their
# output is in $(TEST_LOG), printed after the realtime run's; the status is the first failing run's.
TEST_WORKERS ?= 2
TEST_LOG := out/test-not-realtime.log
IDLE := $(shell command -v chrt >/dev/null 2>&1 && echo "chrt --idle 0" || echo "nice -n 19")
test: $(STAMP)
	@mkdir -p out; rc=0; \
	echo "== make test: the realtime tests (the tests not marked realtime run beside them: $(TEST_LOG)) =="; \
	$(IDLE) $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m "not socketcan and not realtime" \
	  -o cache_dir=.pytest_cache/not-realtime --durations=25 > $(TEST_LOG) 2>&1 & others=$$!; \
	$(BIN)/python -m pytest -q -m "realtime and not socketcan" --durations=25 || rc=$$?; \
	wait $$others || { s=$$?; [ $$rc -ne 0 ] || rc=$$s; }; \
	echo "== make test: the tests not marked realtime ($(TEST_LOG)) =="; cat $(TEST_LOG); \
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
