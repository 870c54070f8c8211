# formation_keeper: two commands for a newcomer.
#   make demo   set up .venv (ROS 2 Jazzy from PyPI wheels) and run the demo
#   make test   set up .venv and run the test suite
# Everything else is optional.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO   ?= demo_out
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export MPLBACKEND := Agg

.PHONY: setup demo test test-soak bench lint clean

setup: $(STAMP)

$(STAMP): requirements.txt requirements-test.txt setup.py package.xml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements-test.txt
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $(STAMP)

# Simulator + supervisor + recorder as three ROS 2 processes over DDS on this machine, a bag,
# then the analysis of that bag (metrics.json and plots), and a headless run for comparison.
demo: setup
	rm -rf $(DEMO)
	$(BIN)/formation-keeper launch config/default.yaml --duration 40 --bag $(DEMO)/bag
	$(BIN)/formation-keeper analyze $(DEMO)/bag --out $(DEMO)/analysis
	$(BIN)/formation-keeper simulate config/default.yaml --duration 60 --out $(DEMO)/simulate
	@echo "demo: bag in $(DEMO)/bag, plots in $(DEMO)/analysis and $(DEMO)/simulate"

test: setup
	$(BIN)/python -m pytest

test-soak: setup
	$(BIN)/python -m pytest --run-soak

bench: setup
	$(BIN)/formation-keeper bench --out benchmarks/results.json

lint: setup
	$(BIN)/ruff check formation_keeper test benchmarks setup.py
	$(BIN)/mypy formation_keeper/core

clean:
	rm -rf $(VENV) build install log $(DEMO) *.egg-info
