# mowerd — the two set-up commands are `make demo` and `make test`; each creates
# the virtual environment it needs on a fresh machine.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: all venv test lint demo bench clean test-vcan test-vcan-sil bench-vcan

all: test

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

# ruff, mypy over the files listed in pyproject.toml's [tool.mypy], and the layout's import
# direction (tests/test_layout.py; README "Layout")
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(PY) -m pytest -q tests/test_layout.py

test: lint
	$(PY) -m pytest -q

# SocketCAN tier: vcan0 directly where the kernel has CAN, else inside a VM.
# test-vcan: the bus-level tests on a real vcan0 (E2E frames, CRC rejection, kernel
# filters, NMEA through a pty) and the process-level SIL (plant and mowerd as separate
# processes on vcan0: nine scenarios); run by .ci/run.
test-vcan: $(STAMP)
	VENV=$(VENV) hil/vm/test-vcan.sh tests/vcan

# test-vcan-sil: only the process-level SIL scenarios.
test-vcan-sil: $(STAMP)
	VENV=$(VENV) hil/vm/test-vcan.sh tests/vcan/test_vcan_sil.py

# Every benchmark script that runs on a plain host, one after the other, each printing its
# tables (README "Benchmarks"): not latency_vcan.py (needs vcan0: make bench-vcan), and
# controllers.py as --quick (the full comparison, 324 runs, takes ~6 CPU minutes: run it by hand).
BENCHMARKS := control_step safety_checks path_prepare plant_cost recording_tap gnss_parse \
              planning export sil_speed replay control_ipc corrections_read fault_flood
bench: $(STAMP)
	@set -e; for b in $(BENCHMARKS); do echo "== benchmarks/$$b.py"; $(PY) benchmarks/$$b.py; done
	@echo "== benchmarks/controllers.py --quick"
	$(PY) benchmarks/controllers.py --quick
	@echo "== benchmarks/adapters.py --quick"
	$(PY) benchmarks/adapters.py --quick

# NMEA-in -> TRACK_CMD-out latency of the mowerd process on vcan0 (same VM boot).
bench-vcan: $(STAMP)
	VENV=$(VENV) hil/vm/test-vcan.sh --script benchmarks/latency_vcan.py

# The main job on the built-in simulator: plan the bundled orchard with IA*, drive it
# in the in-process SIL with F-SMC, record telemetry, write the report, export the logs.
MOWERCTL := $(VENV)/bin/mowerctl
DEMO     ?= out/demo
ORCHARD  := daemon/scenes/demo-orchard.geojson
# start, alleys and goal of the demo orchard (its GeoJSON properties), local metres
ORCHARD_ROUTE := --start 11.5,5 --goal 25.5,35 --via 11.5,20 --via 11.5,35 --via 18.5,35 \
                 --via 18.5,20 --via 18.5,5 --via 25.5,5 --via 25.5,20

demo: $(STAMP)
	rm -rf $(DEMO) && mkdir -p $(DEMO)
	@echo "== plan: IA* over $(ORCHARD)"
	$(MOWERCTL) plan --map $(ORCHARD) $(ORCHARD_ROUTE) --algorithm iastar \
	    -o $(DEMO)/orchard-path.json --json
	@echo "== drive: in-process SIL, F-SMC, RTK noise, slip"
	$(MOWERCTL) sim --path $(DEMO)/orchard-path.json --controller fsmc --seed 1 \
	    --db $(DEMO)/telemetry.sqlite --report $(DEMO)/sim
	@echo "== report and export"
	$(MOWERCTL) report --db $(DEMO)/telemetry.sqlite --run 1 -o $(DEMO)/report
	$(MOWERCTL) export --db $(DEMO)/telemetry.sqlite --what runs --format csv -o $(DEMO)/runs.csv
	$(MOWERCTL) export --db $(DEMO)/telemetry.sqlite --run 1 --what track --format csv \
	    -o $(DEMO)/track.csv
	$(MOWERCTL) export --db $(DEMO)/telemetry.sqlite --run 1 --what fuel --format csv \
	    -o $(DEMO)/fuel.csv
	$(MOWERCTL) export --db $(DEMO)/telemetry.sqlite --run 1 --what vibration --format csv \
	    -o $(DEMO)/vibration.csv
	@echo "== summary ($(DEMO)/report/summary.json)"
	@$(PY) -c "import json,sys; s=json.load(open(sys.argv[1])); \
	    [print(f'{k:24s} {v:.4g}' if isinstance(v, float) else f'{k:24s} {v}') \
	     for k, v in s.items() if not isinstance(v, dict)]" \
	    $(DEMO)/report/summary.json
	@ls $(DEMO) $(DEMO)/report

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache .mypy_cache .hypothesis
