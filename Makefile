# Every target creates .venv and installs the project into it when missing,
# so each works on a fresh machine.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev,sumo]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/apg demo --linger 60

# four workers on two cores, each taking the next test when it is done (worksteal): a
# real-time fleet waiting on loopback leaves its core to a CPU-bound test (777 tests:
# 807 s at -n 2 on a quiet machine, 647 s at -n 4, 677 s at -n 6, where the CPU is the
# limit and a timing test broke; docs/performance.md)
test: $(STAMP) lint
	$(BIN)/pytest -q -n 4 --dist worksteal

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/lint-imports

bench: $(STAMP)
	$(BIN)/apg bench solver --vehicles 4,8,16,32 --trials 20 --seed 0

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
