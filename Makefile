# Two commands on a fresh machine: `make demo` and `make test`. Both create .venv when absent.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.ldd-installed

.PHONY: demo test lint bench install clean

install: $(STAMP)

# torch first, pinned to the CPU build on local disk, so the project's range is already met.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	PATH="$(CURDIR)/$(VENV)/bin:$$PATH" bash pipelines/demo.sh

# Lint first (ruff, configured in pyproject.toml). pytest exits 5 when it collects nothing: that is
# a broken suite, not a pass.
test: $(STAMP)
	$(VENV)/bin/ruff check --quiet .
	@$(PY) -m pytest -q $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; exit $$rc

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(PY) benchmarks/format_io.py
	$(PY) benchmarks/ttyrec_ingest.py
	$(PY) benchmarks/ttyrec_engines.py
	$(PY) benchmarks/env_speed.py
	$(PY) benchmarks/loader.py

clean:
	rm -rf demo-out bench-out .pytest_cache
