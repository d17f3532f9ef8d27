# Two entry points (docs/design.md 3.1): `make run` and `make test`, each on a fresh machine.
VENV    ?= .venv
PYTHON  ?= python3
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed-stamp

.PHONY: run test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# The cell service on the embedded simulated cell, until Ctrl-C (a controlled stop).
run: $(STAMP)
	$(VENV)/bin/cellctl run

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(VENV)/bin/cellctl bench controller

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
