# rovlog — set-up and everyday commands. Everything installs from nothing into .venv.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export RERUN_TELEMETRY_ENABLED := false
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: install demo test lint bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,ray]'
	$(VENV)/bin/rerun analytics disable >/dev/null  # rerun-sdk turns usage analytics on by default
	touch $(STAMP)

demo: install
	$(PY) -m rovlog.demo --out logs/demo --duration 30

test: install
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

lint: install
	$(VENV)/bin/ruff check .

bench: install
	$(PY) bench/record.py
	$(PY) bench/estimator_speed.py
	$(PY) bench/estimator_accuracy.py
	$(PY) bench/closed_loop.py
	$(PY) bench/replay.py
	$(PY) bench/replay_breakdown.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
