# p3d: every job on a fresh machine goes through here.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
P3D    := $(VENV)/bin/p3d
RIG    ?= configs/rig-sim.yaml
VIEWS  ?= 8
PATTERNS ?= gray10-lineshift8
STAMP  := $(shell date +%Y%m%d-%H%M%S)
#: Every package of the resolved environment, pinned (`make lock` refreshes it).
LOCK   := constraints.txt
EXTRAS := test,lint
SCAN   ?= sessions/scan-$(STAMP)

.PHONY: help setup bench-venv lock scan resume calibrate-sim scan-whole bench-whole test lint test-crash bench-status bench-batch bench-real bench bench-patterns bench-patterns-family bench-family bench-colour bench-stages bench-calibration bench-capture verify-sim samples clean-work system-deps

## help: this list of targets.
help:
	@awk '/^## /{sub(/^## /,""); print}' $(MAKEFILE_LIST)

## setup: the virtual environment .venv with p3d and the pinned versions of constraints.txt.
setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml $(LOCK)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -c $(LOCK) pip
	$(PY) -m pip install --quiet -c $(LOCK) -e '.[$(EXTRAS)]'
	$(PY) -m pip check
	touch $@

## bench-venv: a second venv, build/bench-venv, with the benchmark-only `bench` extra (Open3D) for the
## comparisons against an independent pipeline (bench/whole.py's bunny table); .venv stays the product's lock.
BENCH_VENV := build/bench-venv
bench-venv: $(BENCH_VENV)/.installed

$(BENCH_VENV)/.installed: pyproject.toml $(LOCK)
	test -x $(BENCH_VENV)/bin/python || $(PYTHON) -m venv $(BENCH_VENV)
	$(BENCH_VENV)/bin/python -m pip install --quiet -c $(LOCK) pip
	$(BENCH_VENV)/bin/python -m pip install --quiet -c $(LOCK) -e '.[bench]'
	$(BENCH_VENV)/bin/python -m pip check
	touch $@

#: The benches run in the bench venv when it is there (its comparisons then run too), else in .venv.
BENCH_PY = $(if $(wildcard $(BENCH_VENV)/.installed),$(BENCH_VENV)/bin/python,$(PY))

## lock: re-resolve every dependency (newest allowed by pyproject.toml, the bench extra's too) in a
## scratch venv and write the pins to constraints.txt; commit it with the reason.
lock:
	rm -rf build/lock-venv && $(PYTHON) -m venv build/lock-venv
	build/lock-venv/bin/python -m pip install --quiet --upgrade pip
	build/lock-venv/bin/python -m pip install --quiet -e '.[$(EXTRAS),bench]'
	{ echo "# Pinned by \`make lock\` on $$(date -u +%Y-%m-%d) with $$(build/lock-venv/bin/python --version)."; \
	  echo "# make setup and .ci/run install from it; pyproject.toml keeps the ranges."; \
	  build/lock-venv/bin/python -m pip freeze --all --exclude-editable | LC_ALL=C sort -f; } > $(LOCK)
	rm -rf build/lock-venv

## scan: capture a session with the rig (virtual by default), then run every stage
## (PATTERNS=phase-gray or gray-colrow-inv for another pattern set: docs/pattern-sets.md).
scan: $(VENV)/.installed
	$(P3D) capture $(SCAN) --rig-config $(RIG) --views $(VIEWS) --pattern-set $(PATTERNS) --process
	$(P3D) run $(SCAN)
	$(P3D) status $(SCAN)
	$(P3D) report $(SCAN)
	@echo "session:  $(SCAN)"
	@echo "exports:  $(SCAN)/exports/  (DXF, STL, IGES, OBJ, 3DS, XYZ, PLY)"
	@echo "previews: $(SCAN)/work/render/  (contact sheet: $(SCAN)/work/render/contact-sheet.png)"
	@echo "report:   $(SCAN)/report.html"

## scan-whole: two passes of the object with the virtual rig (upright, then on its side), each processed on
## its own, then merged with no prior pose (p3d merge; docs/merge.md) and reported. WHOLE_WIDTH=2048 for full resolution.
WHOLE       ?= sessions/whole-$(STAMP)
WHOLE_WIDTH ?= 1024
scan-whole: $(VENV)/.installed
	$(P3D) capture $(WHOLE)-upright --rig sim --views $(VIEWS) --width $(WHOLE_WIDTH) --process
	$(P3D) capture $(WHOLE)-on-side --rig sim --views $(VIEWS) --width $(WHOLE_WIDTH) --object-pose on-side --process
	$(P3D) merge $(WHOLE) $(WHOLE)-upright $(WHOLE)-on-side
	$(P3D) status $(WHOLE)
	$(P3D) report $(WHOLE)
	@echo "merge:    $(WHOLE)  (merge.json; alignment: $(WHOLE)/work/align/alignment.json)"
	@echo "exports:  $(WHOLE)/exports/"
	@echo "report:   $(WHOLE)/report.html  (the passes in their colours, coverage before and after merging)"

## bench-whole: two passes merged against the truth: alignment, 20 random starts, coverage, fused and mesh
## RMS, times, the Stanford bunny's table (its Open3D column needs make bench-venv first) (bench/whole.py;
## renders and keeps its passes under build/bench/whole/).
WHOLE_ARGS ?= --width 1024 --starts 20 --second-pose on-side
bench-whole: $(VENV)/.installed
	$(BENCH_PY) -m bench.whole $(WHOLE_ARGS)

## calibrate-sim: render a calibration session with the virtual rig and calibrate from it
## (make calibrate-sim CAL=sessions/calib-… WIDTH=1024; writes CAL.calibration.json and its report).
CAL   ?= sessions/calib-$(STAMP)
WIDTH ?= 2048
calibrate-sim: $(VENV)/.installed
	$(P3D) capture-calibration $(CAL) --width $(WIDTH)
	$(P3D) calibrate $(CAL) -o $(CAL).calibration.json

## resume: continue an interrupted capture, then run every stage (make resume SCAN=sessions/scan-…).
resume: $(VENV)/.installed
	$(P3D) capture $(SCAN) --resume --process
	$(P3D) run $(SCAN)
	$(P3D) report $(SCAN)

## test: the whole test suite (installs the system packages it needs first: see system-deps).
test: system-deps $(VENV)/.installed
	$(PY) -m pytest --durations=10

## test-crash: kill p3d run (KILLS times, spread over every stage) and p3d capture --rig sim
## (CAPTURE_KILLS times) with SIGKILL, rerun, compare with a clean run; prints kills / reruns /
## identical / leftovers and fails on any difference (about 1 min a kill on 2 cores).
KILLS ?= 30
CAPTURE_KILLS ?= 4
test-crash: $(VENV)/.installed
	$(PY) tests/crash_harness.py --kills $(KILLS) --capture-kills $(CAPTURE_KILLS)

## bench-status: p3d status on a processed session with and without the raw-digest index
## (make bench-status SESSION=build/s8: render it with p3d capture build/s8 --views 8, p3d run build/s8).
bench-status: $(VENV)/.installed
	$(PY) -m bench.status_speed $(SESSION)

## bench-batch: p3d batch throughput on copies of the sample session: 1 and 2 worker processes
## (speed-up target >= 1.7), and the default layout against p3d run one session after another
## (overhead <= 5 %); make bench-batch BATCH_SESSIONS=8 BATCH_TO=register.
BATCH_SESSIONS ?= 8
BATCH_TO ?= register
bench-batch: $(VENV)/.installed
	$(PY) -m bench.batch --sessions $(BATCH_SESSIONS) --to $(BATCH_TO)

## bench-real: SLStudio's real skull (Gray, 2x3, 3ps) against the authors' cloud, and its six
## calibration poses as boards (needs the shared data: ../shared/data/external or P3D_EXTERNAL_DATA).
bench-real: $(VENV)/.installed
	$(PY) -m bench.real

## bench: accuracy and speed tables against the issue targets, and how fast p3d starts.
bench: $(VENV)/.installed
	$(PY) -m bench.run
	$(PY) -m bench.startup
	$(PY) -m bench.patterns
	$(PY) -m bench.colour

## bench-colour: the colour table alone (renders a 1024 x 768 colour session of 8 views: minutes).
bench-colour: $(VENV)/.installed
	$(PY) -m bench.colour

## lint: ruff (lint rules, import order, and the format check) and mypy with the pydantic plugin, as
## configured in pyproject.toml; CI runs it before the tests. `ruff format .` formats the tree.
lint: $(VENV)/.installed
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

## bench-patterns: the pattern-set table alone (renders one full-resolution view per set on first use).
bench-patterns: $(VENV)/.installed
	$(PY) -m bench.patterns

## bench-patterns-family: phase-gray N=8 P=8 on one full-resolution view of each rig of bench/family.py and the held-out one (renders them on first use).
bench-patterns-family: $(VENV)/.installed
	$(PY) -m bench.patterns --family --held-out

## bench-family: the pipeline's defaults on the family of virtual rigs (bench/family.py; renders
## and caches each under build/family/; FAMILY_ARGS="--width 1024 --views 2" for a quick look).
FAMILY_ARGS ?= --width 2048 --views 8 --held-out
bench-family: $(VENV)/.installed
	$(PY) -m bench.family $(FAMILY_ARGS)

## bench-stages: the later stages' tables on the same session (register vs Open3D, register+fuse+simplify,
## mesh methods, export formats at 2 M points / 1 M faces, render, report size and load time). Needs make bench first.
BENCH_SESSION := build/bench/full-8v
bench-stages: system-deps $(VENV)/.installed
	$(P3D) run $(BENCH_SESSION) --to simplify
	$(PY) -m bench.register_vs_open3d
	$(PY) -m bench.fuse_simplify
	$(PY) -m bench.mesh
	$(PY) -m bench.export --skip-read iges
	$(PY) -m bench.render
	$(PY) -m bench.report

## bench-calibration / bench-capture: render their own full-resolution sessions (long: tens of minutes).
bench-calibration: $(VENV)/.installed
	$(PY) -m bench.calibration
bench-capture: $(VENV)/.installed
	$(PY) -m bench.capture_overlap --width 1024 --views 8 --full

## verify-sim: the acceptance test of VDI/VDE 2634 Part 2 on the virtual rig: renders a sphere (3 positions),
## a ball bar (7) and a plate (6), one view each at 2048x1536, runs p3d verify on each (default decoder and
## --profile precise) and prints PF, PS, SD, F against their targets (long: about 20 minutes on 2 cores).
verify-sim: $(VENV)/.installed
	$(PY) -m bench.verify --profile default --profile precise

## samples: re-render the small checked-in sample sessions under sessions/.
samples: $(VENV)/.installed
	$(PY) -m bench.make_samples

## system-deps: Debian packages the tests need, installed when missing (through sudo when not
## root): assimp reads 3DS and DXF back, Chromium opens the report, libusb lets Open3D import.
SYSTEM_PACKAGES := assimp-utils chromium libusb-1.0-0
system-deps:
	@missing=$$(for p in $(SYSTEM_PACKAGES); do dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q 'install ok installed' || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; \
	  elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then SUDO=sudo; \
	  else echo "system-deps: missing Debian packages:" $$missing "- install them with: sudo apt-get install" $$missing >&2; exit 1; fi; \
	  echo "system-deps: installing" $$missing; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi

clean-work:
	rm -rf sessions/*/work sessions/*/exports
