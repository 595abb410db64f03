# TAWE Lab. `make run` and `make test` work on a fresh clone with only Python 3.11 and make.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

.PHONY: run test lint typecheck unit install clean browser postgres debs test-postgres

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "make: $(PYTHON) not found (Python 3.11 is required)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	@# the bytecode of every installed module and ours, compiled on every core (pip's own pass is
	@# serial: 61 s here, against 28 + 10 s); it must exist before the tests, since with
	@# PYTHONDONTWRITEBYTECODE set (as on this VM) nothing else ever writes it, and every process
	@# would compile each module it imports from source again
	$(PY) -m pip install --quiet --no-compile -e ".[dev]"
	$(PY) -m compileall -q -j 0 $$($(PY) -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])') \
	  tawe_engine tawe_lab tawe_cli server devices db experiments benchmarks tools >/dev/null
	@touch $(STAMP)

install: $(STAMP)

# The lab service in sim mode with an SQLite file; prints the URL (and, at the first start, the
# admin API token).
run: $(STAMP)
	$(VENV)/bin/tawe serve --sim --db sqlite:///tawe.db

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

typecheck: $(STAMP)
	$(VENV)/bin/mypy

# The suite (tools/run_tests.py, docs/architecture.md "Tests"): Debian's chromium and postgresql
# (`make debs`, when missing) and ruff and mypy beside the kernels' first compile; the numerical
# tests over both cores (pytest-xdist); the tests on the wall clock (marker `realtime`: engine
# workers, emulators, the rig, the service, the browser) one after another; the kernels' tests
# again with numba compiling for a generic x86-64 CPU (no AVX), so a result that holds only on
# this machine's instruction set fails here; the database and service tests on PostgreSQL
# (Debian's; a throwaway server on a unix socket, a fresh database per test; the schemathesis
# pass is not repeated there: it fuzzes validation, not the database). Where the engine's worker
# gets SCHED_FIFO, the CPU-bound passes run beside the wall-clock ones at niceness 19; elsewhere
# every pass runs alone.
# `make unit` is the same without ruff and mypy; `pytest -m "not slow and not realtime"` is the
# inner loop.
TEST_PASSES := warm-kernels numerics generic-cpu realtime browser postgres-numerics postgres-realtime

test: $(STAMP)
	$(PY) tools/run_tests.py

unit: $(STAMP)
	$(PY) tools/run_tests.py --only debian-packages $(TEST_PASSES)

# Debian's packages the tests need, installed with apt when missing, in one transaction: Chromium
# for the browser tests (Playwright drives Debian's: it cannot download its own browser here; the
# session report's PDF is printed by it), poppler-utils (pdftotext, pdftoppm) to read that PDF
# back, and PostgreSQL for the database tests. `make debs` installs both (run_tests.py starts it beside the
# first passes: on a new machine it takes about a minute, mostly Chromium's download and
# unpacking); `make browser` and `make postgres` one each.
DEBS ?= chromium poppler-utils postgresql

debs:
	@missing=""; for pkg in $(DEBS); do case $$pkg in \
	  chromium) command -v chromium >/dev/null 2>&1 || missing="$$missing chromium";; \
	  poppler-utils) command -v pdftotext >/dev/null 2>&1 || missing="$$missing poppler-utils";; \
	  postgresql) ls /usr/lib/postgresql/*/bin/postgres >/dev/null 2>&1 || missing="$$missing postgresql";; \
	  *) echo "make: no check for Debian package $$pkg"; exit 1;; esac; done; \
	if [ -n "$$missing" ]; then \
	  echo "make: installing$$missing (Debian) for the tests"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	else echo "make: $(DEBS) installed"; fi

browser:
	@$(MAKE) --no-print-directory debs DEBS="chromium poppler-utils"

postgres:
	@$(MAKE) --no-print-directory debs DEBS=postgresql

test-postgres: $(STAMP) postgres
	$(PY) tools/run_tests.py --only postgres-numerics postgres-realtime

clean:
	rm -rf $(VENV) results .pytest_cache .mypy_cache .ruff_cache .numba-generic
