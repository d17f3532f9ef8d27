# Two entry points (docs/design.md 3.1): `make run` and `make test`, each on a fresh machine.
VENV    ?= .venv
PYTHON  ?= python3
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed-stamp

.PHONY: run test test-hil lint bench hil clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# The cell service on the embedded simulated cell, until Ctrl-C (a controlled stop):
# REST on 127.0.0.1:8080 (/docs), Zenoh on tcp/127.0.0.1:7447. The API tokens are in
# cellctl-data/tokens (written once, mode 600; docs/service.md).
run: $(STAMP)
	@$(VENV)/bin/cellctl tokens cellctl-data/tokens --keep
	@echo "cellctl: REST on http://127.0.0.1:8080/docs, tokens in cellctl-data/tokens"
	$(VENV)/bin/cellctl run --tokens-file cellctl-data/tokens

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

# Hardware-in-the-loop for a person: the simulated cell served as CANopen devices and a
# camera (python -m sim_backend serve), and the service on config/hil.yaml against it,
# one cable (experiment 1); the server is stopped afterwards.
hil: $(STAMP)
	@mkdir -p cellctl-data; rm -f cellctl-data/hil-server.log; \
	  $(PY) -m sim_backend serve --config config/hil.yaml --scenario exp1 \
	    > cellctl-data/hil-server.log & \
	  srv=$$!; trap "kill $$srv 2>/dev/null" EXIT; \
	  for i in $$(seq 300); do grep -q hil_ready cellctl-data/hil-server.log && break; \
	    kill -0 $$srv 2>/dev/null || { echo "make hil: the HIL server exited"; exit 1; }; \
	    sleep 0.1; done; \
	  grep -q hil_ready cellctl-data/hil-server.log || { echo "make hil: no hil_ready in 30 s"; exit 1; }; \
	  $(VENV)/bin/cellctl run --config config/hil.yaml --cables 1 --first-seed 0

# The hardware-in-the-loop tests alone (they are part of `make test` too): commissioning
# over the link between processes, the camera in shared memory, experiment 1 over HIL.
test-hil: $(STAMP)
	$(PY) -m pytest -q tests/test_hil.py

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(VENV)/bin/cellctl bench controller

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
