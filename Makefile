# Everything from a fresh clone: each target creates the virtual environment when it is missing.
# DDS stays on this machine (LOCALHOST discovery) in every target.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST

.PHONY: demo test bench soak lint venv clean mutate

$(STAMP): requirements.txt requirements-dev.txt setup.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements-dev.txt
	$(PY) -m pip install --quiet --no-deps -e .
	touch $(STAMP)

venv: $(STAMP)

# The main job: Example-1 with scheme-2 over ROS topics in lockstep, recorded and checked.
demo: $(STAMP)
	AMENT_PREFIX_PATH=$(abspath $(VENV)) $(VENV)/bin/esc_ros demo --example 1 --scheme scheme2 --out out/demo.mcap --overwrite

test: $(STAMP)
	AMENT_PREFIX_PATH=$(abspath $(VENV)) $(PY) -m pytest -q -n 2 --dist loadgroup --durations=15

bench: $(STAMP)
	AMENT_PREFIX_PATH=$(abspath $(VENV)) $(PY) benchmarks/run_all.py

# A day of Example-1 at 100 Hz in lockstep, recorded in 1-hour files (not in CI: about an hour).
soak: $(STAMP)
	AMENT_PREFIX_PATH=$(abspath $(VENV)) $(PY) benchmarks/soak.py

# Mutation testing (not part of CI: hours on 2 cores); the report lists every survivor.
MUTMUT := mutmut==3.8.1
mutate: $(STAMP)
	$(PY) -m pip install --quiet $(MUTMUT)
	AMENT_PREFIX_PATH=$(abspath $(VENV)) $(VENV)/bin/mutmut run --max-children 2 || true
	AMENT_PREFIX_PATH=$(abspath $(VENV)) $(PY) scripts/mutation_report.py --update docs/mutation-report.md

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build install log .pytest_cache
