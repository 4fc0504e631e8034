# reflexjax — two commands on a fresh machine: `make demo` (sets up and runs the main job), `make test`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# pytest-xdist processes for `make test`, one per core of CI's 2 (each test file stays in one of them)
TEST_WORKERS ?= 2
export JAX_PLATFORMS ?=

.PHONY: install test test-fast demo bench lint clean

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $@

test: lint
	$(BIN)/python -m pytest tests -n $(TEST_WORKERS) --dist loadfile

test-fast: lint
	$(BIN)/python -m pytest tests -m fast

demo: install
	$(BIN)/reflexjax demo --out out/demo

bench: install
	$(BIN)/python benchmarks/bench_throughput.py --device cpu --out benchmarks/results_cpu.json

lint: install
	$(BIN)/ruff check reflexjax tests benchmarks
	$(BIN)/ruff format --check reflexjax tests benchmarks

clean:
	rm -rf out runs .pytest_cache
