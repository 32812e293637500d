# Set-up and main jobs. `make demo` and `make test` build .venv themselves.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

# First Python >= 3.12 that actually runs (pyenv shims may exist without the version).
PYTHON_BOOT := $(shell for p in python3.14 python3.13 python3.12 $$HOME/.pyenv/versions/3.1[2-9]*/bin/python3 /usr/bin/python3 python3; do \
	if command -v $$p >/dev/null 2>&1 && $$p -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1; then echo $$p; break; fi; done)

.PHONY: demo test test-slow check docs durations lint bench notebooks clean venv

# pytest-xdist: one worker per core, at most 4 (each worker imports JAX and fits its own
# session fixtures); `make test PYTEST_WORKERS=0` runs in this process. --dist loadgroup:
# tests/conftest.py keeps each module on one worker (its fixtures compile once) and, with
# --no-loadscope-reorder, hands out the groups with the most recorded seconds first.
PYTEST_WORKERS ?= $(shell n=$$(nproc 2>/dev/null || echo 2); echo $$(( n < 4 ? n : 4 )))
XDIST := -n $(PYTEST_WORKERS) --dist loadgroup --no-loadscope-reorder

venv: $(STAMP)

$(STAMP): pyproject.toml
	@if [ -z "$(PYTHON_BOOT)" ]; then echo "error: no Python >= 3.12 found (tried python3.14, python3.13, python3.12, ~/.pyenv/versions/3.1x); install one and retry" >&2; exit 1; fi
	@echo "using $(PYTHON_BOOT) ($$($(PYTHON_BOOT) --version))"
	$(PYTHON_BOOT) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/lrfcal demo

# The fast suite (the README's test command); bash's `time` prints its wall time last.
test: $(STAMP)
	time ( set -ex; \
	  $(VENV)/bin/ruff check src tests benchmarks docs/_ext docs/conf.py; \
	  $(VENV)/bin/ruff format --check src tests benchmarks docs/_ext docs/conf.py; \
	  $(VENV)/bin/lint-imports; \
	  $(PY) -m pytest -m "not slow" $(XDIST) )

# The long journeys, the 2000-example fuzz profile, the big SBC runs, the whole benchmark
# harness and the notebook executions; CI runs them too.
test-slow: $(STAMP)
	time $(PY) -m pytest -m slow $(XDIST)

# Everything CI runs (.ci/run): lint and the fast suite, the slow tests, the demo, the docs.
check: $(STAMP)
	$(MAKE) test
	$(MAKE) test-slow
	$(MAKE) demo
	$(MAKE) docs

DOCS_STAMP := $(VENV)/.docs-installed

$(DOCS_STAMP): $(STAMP)
	$(PY) -m pip install --quiet -e '.[test,docs]'
	touch $(DOCS_STAMP)

# The documentation: docs/ -> docs/_build/html/index.html. Offline once installed;
# warnings are errors.
docs: $(DOCS_STAMP)
	time $(PY) -m sphinx -W --keep-going -q -b html docs docs/_build/html

# Rerun the fast suite and rewrite the slowest-15 table in docs/contributing.md.
durations: $(STAMP)
	$(PY) benchmarks/suite_durations.py -- -m "not slow" $(XDIST)

lint: $(STAMP)
	$(VENV)/bin/ruff check --fix src tests benchmarks docs/_ext docs/conf.py
	$(VENV)/bin/ruff format src tests benchmarks docs/_ext docs/conf.py

bench: $(STAMP)
	$(VENV)/bin/lrfcal bench --out bench-results

notebooks: $(STAMP)
	$(PY) -m lrfcal.report.notebooks --execute-all

clean:
	rm -rf $(VENV) .pytest_cache bench-results docs/_build docs/_generated docs/tutorials/*.ipynb
