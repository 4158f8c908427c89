# Two commands for a newcomer (both idempotent):
#   make run   - set everything up, then start the study server on the embedded SQLite default
#   make test  - set everything up (incl. Chromium for browser tests and nginx for the proxy test),
#                then run the whole test suite
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
STAMP := $(VENV)/.installed

.PHONY: run test test-quick setup browser proxy bench clean

$(PY):
	python3 -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip

# torch first, pinned: the CPU wheel. An unconstrained `torch` would pull a multi-GB CUDA build.
$(STAMP): $(PY) pyproject.toml
	$(PIP) install --quiet torch==2.13.0
	$(PIP) install --quiet -e '.[test,phrases]'
	touch $(STAMP)

setup: $(STAMP)

# Debian's Chromium for the Playwright browser tests (never a downloaded browser build).
browser:
	@command -v chromium >/dev/null || (apt-get update -qq && apt-get install -y -qq chromium chromium-driver)

# Debian's nginx for the reverse-proxy test (deploy/nginx.conf in front of two app hosts).
proxy:
	@command -v nginx >/dev/null || test -x /usr/sbin/nginx || (apt-get update -qq && apt-get install -y -qq nginx)

run: setup
	$(VENV)/bin/tidysim db upgrade
	$(VENV)/bin/tidysim serve

# Two test processes (pytest-xdist), each taking whole files so a module's fixtures are built once:
# most tests wait on a browser, a server or a subprocess, so two processes keep both cores busy.
TEST_WORKERS ?= 2
test: setup browser proxy
	$(VENV)/bin/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

# The quick loop while developing: unit and API tests on SQLite, without the browser, PostgreSQL,
# multi-process and longer training tests (those run in `make test`). Collection, measured
# 2026-12-16 on this 2-core machine while shared (load average 18-45, not idle), CPU s (user+sys),
# `import torch` alone 3.0-4.1 s in the same runs: 21-28 s (5-8x torch; 38-41 s = 10-11x before
# the fuzzer's schema was loaded lazily), 17 s where Python may cache bytecode (this machine sets
# PYTHONDONTWRITEBYTECODE=1: every run recompiles the code and re-rewrites the tests). The whole
# run could not be timed at that load; to re-measure on an idle machine (goal: under 3 min).
QUICK_TESTS := -m "not browser and not postgres and not slow and not reliability" --ignore=tests/browser --ignore=tests/reliability
test-quick: setup
	$(VENV)/bin/python -m pytest -q $(QUICK_TESTS)

bench: setup
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache
