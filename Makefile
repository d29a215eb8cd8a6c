# The visible pipeline: one target per stage, file to file, rebuilt only when its inputs change.
#   make pipeline [MODEL=models/<name>.toml]   model file -> generated C + build/<name>/ report
#   make test                                   the whole test suite (what CI runs; about 3-4 min)
#   make test-fast                              the edit-test loop: the suite without the tests marked slow
#   make check [MODEL=...]                      symbolic derivation checks for a model
#   make bench                                  speed figures (not asserted anywhere)
MODEL ?= models/two_link.toml
NAME  := $(basename $(notdir $(MODEL)))
BUILD := build/$(NAME)
PY    := .venv/bin/python
export PYTHONPATH := $(CURDIR)
export MPLBACKEND := Agg

.PHONY: setup pipeline model design code report experiment check test test-fast bench clean
.DEFAULT_GOAL := pipeline

# Set-up: a virtual environment with the pinned dependencies. The stamp makes a second run a no-op
# (silent); the first run says what it installs before pip's minute of quiet (`make pipeline` too).
LOCKED := $(shell grep -c '^[A-Za-z0-9]' requirements.lock)
setup: .venv/.installed
	@:
.venv/.installed: requirements.lock
	@if test -x $(PY); then echo "setup: installing $(LOCKED) pinned packages from requirements.lock into .venv"; \
	else echo "setup: creating .venv and installing $(LOCKED) pinned packages from requirements.lock (about 1 min, first run only)"; fi
	@test -x $(PY) || python3 -m venv .venv
	@$(PY) -m pip install --disable-pip-version-check -q -r requirements.lock
	@touch $@
	@echo "setup: .venv ready"
# The build backend, pinned, so that `pip install --no-build-isolation .` works offline (tests/test_install.py).
BUILD_PINS := setuptools==80.9.0
BUILD_STAMP := .venv/.build-$(subst =,,$(BUILD_PINS))
setup: $(BUILD_STAMP)
$(BUILD_STAMP): .venv/.installed
	@$(PY) -m pip install --disable-pip-version-check -q $(BUILD_PINS)
	@touch $@

# the shared plumbing every stage imports (errors, CLI, atomic output), and the model file's defaults
# (not tsfuzzy/__main__.py: the `tsfuzzy` command, which no stage imports)
COMMON_SRC   := $(filter-out tsfuzzy/__main__.py,$(wildcard tsfuzzy/*.py)) modelgen/spec.py
MODELGEN_SRC := $(wildcard modelgen/*.py) $(COMMON_SRC)
LMI_SRC      := $(wildcard lmi/*.py) $(COMMON_SRC)
CODEGEN_SRC  := $(filter-out codegen/harness.py codegen/experiment.py codegen/reference_np.py,$(wildcard codegen/*.py)) lmi/implemented.py lmi/sampled.py $(COMMON_SRC)
HARNESS_SRC  := harness/harness.c $(wildcard harness/*.py) codegen/functions.py $(COMMON_SRC)
EXPERIMENT_SRC := $(wildcard experiment/*.py) codegen/reference_np.py lmi/implemented.py lmi/sampled.py lmi/loop_certificate.py lmi/synthesis.py $(COMMON_SRC)
GEN          := generated/$(NAME)

# Stage 1, modelgen: model file -> certified T-S descriptor model.
$(BUILD)/model.json: $(MODEL) $(MODELGEN_SRC) .venv/.installed
	@$(PY) -m tsfuzzy validate $(MODEL)
	@$(PY) -m modelgen build $(MODEL) --out $(BUILD)

# Stage 2, lmi: T-S model + [design] -> certified gains (design.json).
$(BUILD)/design.json: $(BUILD)/model.json $(LMI_SRC)
	@$(PY) -m lmi $(BUILD)/model.json --out $(BUILD)

# Stage 3, codegen: design.json -> dependency-free C in generated/<name>/.
$(GEN)/$(NAME).h: $(BUILD)/design.json $(CODEGEN_SRC)
	@$(PY) -m codegen $(BUILD)/design.json --out $(GEN)

# Stage 4, the C harness: closed loop for every controller -> report.json.
$(BUILD)/report.json: $(GEN)/$(NAME).h $(HARNESS_SRC)
	@$(PY) -m harness $(BUILD)/design.json

# Stage 5, the experiment: the seed's Sec. 5 reproduced (Tab. 1, figures, H-infinity, robustness, Monte Carlo).
$(BUILD)/REPORT.md: $(BUILD)/report.json $(EXPERIMENT_SRC)
	@$(PY) -m experiment $(BUILD)/design.json

model: $(BUILD)/model.json
design: $(BUILD)/design.json
code: $(GEN)/$(NAME).h
report: $(BUILD)/report.json
experiment: $(BUILD)/REPORT.md

pipeline: $(BUILD)/REPORT.md

check: .venv/.installed
	@$(PY) -m modelgen check $(MODEL)

test: .venv/.installed $(BUILD_STAMP)
	@$(PY) -m pytest

# Not the slow tests (pyproject.toml's `slow` marker: the install, the three-link arm, the BLAS-kernel
# reruns, the Dask cluster, the two-link syntheses, the sanitizer builds): about a minute, for the
# edit-test loop. `make test` (CI) before pushing.
test-fast: .venv/.installed
	@$(PY) -m pytest -m "not slow"

bench: .venv/.installed
	@$(PY) -m tests.bench

clean:
	rm -rf build
