# TAWE Lab. `make run` and `make test` work on a fresh clone with only Python 3.11 and make.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

.PHONY: run test lint typecheck unit install clean browser postgres test-postgres

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "make: $(PYTHON) not found (Python 3.11 is required)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev]"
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

# The browser tests drive Debian's Chromium through Playwright (Playwright cannot download its
# own browser here): install it with apt when it is missing.
browser:
	@command -v chromium >/dev/null 2>&1 || { \
	  echo "make: installing chromium (Debian) for the browser tests"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; }

# The suite in three passes. The numerical tests spread over both cores (pytest-xdist); the
# tests on the wall clock (marker `realtime`: engine workers, emulators, the rig, the service,
# the browser) then run alone, one after another, so no test's deadlines share the machine
# with another test's number crunching. Last, the numerical tests again with numba compiling for
# a generic x86-64 CPU (no AVX): a result that holds only on this machine's instruction set fails
# here, not on the next machine. `pytest -m "not slow and not realtime"` is the inner loop.
PYTEST := $(VENV)/bin/pytest -p no:cacheprovider
NUMERIC_TESTS := tests/tawe_engine tests/devices/test_sim_plant.py tests/experiments

unit: $(STAMP) browser
	$(PYTEST) -n 2 --dist loadgroup -m "not realtime"
	$(PYTEST) -m realtime
	NUMBA_CPU_NAME=generic NUMBA_CACHE_DIR=$(CURDIR)/.numba-generic $(PYTEST) -n 2 -m "not realtime" $(NUMERIC_TESTS)

# The database and service tests again on PostgreSQL (Debian's, installed with apt when missing):
# tools/with_postgres.py starts a throwaway server on a unix socket and every test gets a fresh
# database in it. The schemathesis pass is not repeated there: it fuzzes the API's validation,
# which does not depend on the database.
postgres:
	@ls /usr/lib/postgresql/*/bin/postgres >/dev/null 2>&1 || { \
	  echo "make: installing postgresql (Debian) for the PostgreSQL tests"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null; }

test-postgres: $(STAMP) postgres
	$(PY) tools/with_postgres.py -- $(PYTEST) tests/db tests/server --ignore=tests/server/test_openapi_fuzz.py

test: lint typecheck unit test-postgres

clean:
	rm -rf $(VENV) results .pytest_cache .mypy_cache .ruff_cache .numba-generic
