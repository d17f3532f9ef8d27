# Two entry points (DESIGN.md 3.1): `make run` and `make test`, each on a fresh machine.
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

# The long-running service does not exist yet: until it does, `make run` runs one
# closed-loop simulation of the paper's experiment 1 and prints its JSON summary.
run: $(STAMP)
	@echo "make run: the service is not built yet; running 'cellctl sim exp1 --json' instead"
	$(VENV)/bin/cellctl sim exp1 --json

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(VENV)/bin/cellctl bench controller

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
