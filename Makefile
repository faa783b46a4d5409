# `make test` and `make demo` build their own virtual environment from this repository's files.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
RUNTIME_STAMP := $(VENV)/.installed-runtime
STAMP := $(VENV)/.installed

.PHONY: test test-fast demo lint bench clean

# the runtime only (what `make demo` uses); the test extras (pytest, dask, playwright, ...) on top for `make test`
# aoi_trace/_kernel.c is compiled by the install (pyproject.toml's ext-modules): a change to it reinstalls
$(RUNTIME_STAMP): pyproject.toml aoi_trace/_kernel.c
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e .
	touch $(RUNTIME_STAMP)

$(STAMP): $(RUNTIME_STAMP) pyproject.toml
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

# the whole suite on every core (pytest-xdist, one worker per core): each worker starts on a contiguous
# share of the tests (a file's module fixtures built once per worker) and takes over the rest of
# another's share when its own runs out (--dist worksteal)
# Bytecode is cached for the run even where the environment says not to (PYTHONDONTWRITEBYTECODE unset):
# the suite starts hundreds of interpreters, and without the cache each one compiles the package again and
# pytest rewrites every test module again (half of the collection's time); __pycache__/ is ignored by git.
# One BLAS thread, as the command line asks for itself (aoi_trace/commands/blas.py): each worker's OpenBLAS
# threads would spin beside the other worker (the whole suite 545 → 517 s of CPU).
PYTEST_WORKERS ?= auto
test: $(STAMP)
	$(BIN)/ruff check aoi_trace recorders analysis tests benchmarks scripts
	$(BIN)/python scripts/typecheck.py
	env -u PYTHONDONTWRITEBYTECODE OPENBLAS_NUM_THREADS=1 $(BIN)/pytest -q -n $(PYTEST_WORKERS) --dist worksteal

# the edit-test loop: no lint, no slow examples, no end-to-end runs of the console script (tests/cli);
# stops at the first failure. `make test` (what CI runs) runs everything.
test-fast: $(STAMP)
	env -u PYTHONDONTWRITEBYTECODE OPENBLAS_NUM_THREADS=1 $(BIN)/pytest -q -n $(PYTEST_WORKERS) --dist worksteal -x -m 'not slow' --ignore=tests/cli

demo: $(RUNTIME_STAMP)
	$(BIN)/aoi-trace demo

# mypy --strict over the package as installed (aoi_trace, aoi_trace.recorders, aoi_trace.analysis):
# scripts/typecheck.py maps recorders/ and analysis/ to their package names, which mypy cannot do alone
lint: $(STAMP)
	$(BIN)/ruff check aoi_trace recorders analysis tests benchmarks scripts
	$(BIN)/python scripts/typecheck.py

bench: $(STAMP)
	for b in theory startup record mcap_writer reader analyze view replay sweep sweep_points doctor age; do \
		echo "== benchmarks/bench_$$b.py"; $(BIN)/python benchmarks/bench_$$b.py || exit 1; done

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .mypy_tree
