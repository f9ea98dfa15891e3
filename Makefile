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

# two workers: most of the suite's wall time is real-time fleets waiting on loopback,
# so the second core overlaps them with the CPU-bound tests (524 s -> 305 s, one run)
test: $(STAMP) lint
	$(BIN)/pytest -q -n 2

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/lint-imports

bench: $(STAMP)
	$(BIN)/apg bench solver --vehicles 4,8,16,32 --trials 20 --seed 0

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
