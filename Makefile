# mowerd — the two set-up commands are `make demo` and `make test`; each creates
# the virtual environment it needs on a fresh machine.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: all venv test lint demo bench clean test-vcan test-vcan-sil bench-vcan web-demo fuzz bytecode

all: test

$(STAMP): pyproject.toml setup.py drivers/gnss/_binscan.c
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

# Bytecode for the project's own modules (only what changed is rewritten). Where
# PYTHONDONTWRITEBYTECODE is set (this CI machine) or the tree is read-only (the vcan0 VM),
# every process would otherwise compile them from source at each start: mowerd's start-up
# (three interpreters in a row) took 7.5 s instead of 2.0 s here, and about 16x that in the VM.
bytecode: $(STAMP)
	@$(PY) -m compileall -q daemon drivers dbc hil benchmarks >/dev/null

# ruff, mypy over the files listed in pyproject.toml's [tool.mypy], and the layout's import
# direction (tests/test_layout.py; README "Layout")
lint: bytecode
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(PY) -m pytest -q tests/test_layout.py

test: lint
	$(PY) -m pytest -q

# The property tests (every test module that uses hypothesis) with fresh random examples,
# FUZZ_RUNS times; `make test` draws them from a fixed seed (tests/conftest.py). Keep what
# this finds as an @example on the test.
FUZZ_RUNS ?= 5
fuzz: bytecode
	@set -e; for i in $$(seq $(FUZZ_RUNS)); do \
	  HYPOTHESIS_PROFILE=explore $(PY) -m pytest -q -p no:cacheprovider \
	    $$(grep -l '^from hypothesis' tests/*.py); done

# SocketCAN tier: vcan0 directly where the kernel has CAN, else inside a VM.
# test-vcan: the bus-level tests on a real vcan0 (E2E frames, CRC rejection, kernel
# filters, NMEA through a pty) and the process-level SIL (plant and mowerd as separate
# processes on vcan0: nine scenarios); run by .ci/run.
test-vcan: bytecode
	VENV=$(VENV) hil/vm/test-vcan.sh tests/vcan

# test-vcan-sil: only the process-level SIL scenarios.
test-vcan-sil: bytecode
	VENV=$(VENV) hil/vm/test-vcan.sh tests/vcan/test_vcan_sil.py

# Every benchmark script that runs on a plain host, one after the other, each printing its
# tables (README "Benchmarks"): not latency_vcan.py (needs vcan0: make bench-vcan), and
# controllers.py as --quick (the full comparison, 324 runs, takes ~6 CPU minutes: run it by hand).
BENCHMARKS := control_step safety_checks path_prepare plant_cost recording_tap gnss_parse \
              planning export sil_speed replay control_ipc corrections_read fault_flood \
              mqtt web live_coverage
bench: bytecode
	@set -e; for b in $(BENCHMARKS); do echo "== benchmarks/$$b.py"; $(PY) benchmarks/$$b.py; done
	@echo "== benchmarks/controllers.py --quick"
	$(PY) benchmarks/controllers.py --quick
	@echo "== benchmarks/adapters.py --quick"
	$(PY) benchmarks/adapters.py --quick

# NMEA-in -> TRACK_CMD-out latency of the mowerd process on vcan0 (same VM boot).
bench-vcan: bytecode
	VENV=$(VENV) hil/vm/test-vcan.sh --script benchmarks/latency_vcan.py

# The main job on the built-in simulator: plan the bundled orchard with IA*, drive it
# in the in-process SIL with F-SMC, record telemetry, write the report, export the logs.
MOWERCTL := $(VENV)/bin/mowerctl
DEMO     ?= out/demo
ORCHARD  := daemon/scenes/demo-orchard.geojson

demo: bytecode
	rm -rf $(DEMO) && mkdir -p $(DEMO)
	@echo "== plan: a coverage mission for $(ORCHARD) (headlands, lanes, turns, IA* transits)"
	@echo "   for the SIL config with vehicle.pivot_turns = true: the rings reach into their corners"
	sed 's/^pivot_turns = false/pivot_turns = true/' daemon/examples/sil.toml > $(DEMO)/sil.toml
	$(MOWERCTL) plan --coverage --map $(ORCHARD) --config $(DEMO)/sil.toml \
	    -o $(DEMO)/orchard-mission.json
	@echo "== mow: in-process SIL, F-SMC, RTK noise, slip; driven coverage from truth"
	$(MOWERCTL) sim --path $(DEMO)/orchard-mission.json --controller fsmc --seed 1 \
	    --config $(DEMO)/sil.toml --db $(DEMO)/telemetry.sqlite --report $(DEMO)/sim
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

# The live SIL (mowerctl sil-live: the real service against the plant, the demo orchard) and
# the web app in front of it, with a fresh operator password; prints the URL.  Ctrl-C ends both.
WEB_DEMO ?= out/web-demo
WEB_PORT ?= 8080
web-demo: bytecode
	rm -rf $(WEB_DEMO) && mkdir -p $(WEB_DEMO)
	@pw=$$($(PY) -c "import secrets; print(secrets.token_urlsafe(9))"); \
	echo "$$pw" | $(VENV)/bin/mowerd-web passwd --users $(WEB_DEMO)/users operator >/dev/null; \
	$(MOWERCTL) sil-live --dir $(WEB_DEMO)/sil --log-level warning >$(WEB_DEMO)/sil-live.log 2>&1 & \
	sil=$$!; trap 'kill $$sil 2>/dev/null; wait $$sil' EXIT INT TERM; \
	until grep -q "uploaded and selected" $(WEB_DEMO)/sil-live.log; do \
	    kill -0 $$sil 2>/dev/null || { cat $(WEB_DEMO)/sil-live.log; exit 1; }; sleep 0.5; done; \
	echo "web-demo: http://127.0.0.1:$(WEB_PORT)/  user operator, password $$pw (Ctrl-C ends it)"; \
	echo "web-demo: mowerctl status --socket $(WEB_DEMO)/sil/control.sock; sil-live's log $(WEB_DEMO)/sil-live.log"; \
	$(VENV)/bin/mowerd-web serve --config $(WEB_DEMO)/sil/mowerd.toml --users $(WEB_DEMO)/users \
	    --field $(ORCHARD) --cache-dir $(WEB_DEMO)/web --port $(WEB_PORT) --log-level warning

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache .mypy_cache .hypothesis
	find daemon drivers dbc hil benchmarks tests -name __pycache__ -prune -exec rm -rf {} +
