# mowerd — the two set-up commands are `make demo` and `make test`; each creates
# the virtual environment it needs on a fresh machine.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: all venv test lint demo bench clean test-vcan

all: test

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: lint
	$(PY) -m pytest -q

# SocketCAN tier: vcan0 directly where the kernel has CAN, else inside a VM.
test-vcan: $(STAMP)
	VENV=$(VENV) hil/vm/test-vcan.sh

demo: $(STAMP)
	$(VENV)/bin/mowerctl gnss parse daemon/examples/capture-mixed.nmea --origin 52.0,5.0 | head -n 5

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache .hypothesis
