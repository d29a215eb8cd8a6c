# The visible pipeline: one target per stage, file to file, rebuilt only when its inputs change.
#   make pipeline [MODEL=models/<name>.toml]   model file -> generated C + build/<name>/ report
#   make test                                   the whole test suite
#   make check [MODEL=...]                      symbolic derivation checks for a model
#   make bench                                  speed figures (not asserted anywhere)
MODEL ?= models/two_link.toml
NAME  := $(basename $(notdir $(MODEL)))
BUILD := build/$(NAME)
PY    := .venv/bin/python
export PYTHONPATH := $(CURDIR)
export MPLBACKEND := Agg

.PHONY: setup pipeline model check test bench clean
.DEFAULT_GOAL := pipeline

# Set-up: a virtual environment with the pinned dependencies. The stamp makes a second run a no-op.
setup: .venv/.installed
.venv/.installed: requirements.lock
	@test -x $(PY) || python3 -m venv .venv
	@$(PY) -m pip install --disable-pip-version-check -q -r requirements.lock
	@touch $@
	@echo "setup: .venv ready (pinned in requirements.lock)"

MODELGEN_SRC := $(wildcard modelgen/*.py)

$(BUILD)/model.json: $(MODEL) $(MODELGEN_SRC) .venv/.installed
	@$(PY) -m modelgen build $(MODEL) --out $(BUILD)

model: $(BUILD)/model.json

pipeline: $(BUILD)/model.json

check: .venv/.installed
	@$(PY) -m modelgen check $(MODEL)

test: .venv/.installed
	@$(PY) -m pytest

bench: .venv/.installed
	@$(PY) -m tests.bench

clean:
	rm -rf build
