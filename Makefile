# snce_nav — everything builds into .venv at the repo root from pinned requirements.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.snce_nav-installed

.PHONY: venv demo test bench clean

$(STAMP): requirements.txt setup.py setup.cfg
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --disable-pip-version-check -q -r requirements.txt
	$(BIN)/pip install --disable-pip-version-check -q --no-deps --no-build-isolation -e .
	touch $(STAMP)

venv: $(STAMP)

# The main job: closed-loop evaluation of the default policy on CrowdNav's 500 test cases.
demo: $(STAMP)
	$(BIN)/snce-nav evaluate --episodes 500 --phase test --json results/demo.json

test: $(STAMP)
	$(BIN)/python -m pytest -q -p no:cacheprovider tests

bench: $(STAMP)
	$(BIN)/snce-nav bench --json results/bench.json

clean:
	rm -rf $(VENV) build *.egg-info results
