# The visible pipeline: one target per stage, file to file, rebuilt only when its inputs change.
#   make pipeline [MODEL=models/<name>.toml]   model file -> generated C + build/<name>/ report
#   make test                                   the whole test suite (what CI runs; about 17 min on 2 cores)
#   make test-fast                              the edit-test loop: the suite without the tests marked slow
#   make check [MODEL=...]                      symbolic derivation checks for a model
#   make bench                                  speed figures (not asserted anywhere)
MODEL ?= models/two_link.toml
NAME  := $(basename $(notdir $(MODEL)))
BUILD := build/$(NAME)
PY    := .venv/bin/python
export PYTHONPATH := $(CURDIR)
export MPLBACKEND := Agg

.PHONY: setup pipeline staged-pipeline model design code report experiment check test test-fast bench clean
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
# (not tsfuzzy/__main__.py: the `tsfuzzy` command, which no stage imports; nor tsfuzzy/staging.py, the
# staging of `make pipeline`)
COMMON_SRC   := $(filter-out tsfuzzy/__main__.py tsfuzzy/staging.py,$(wildcard tsfuzzy/*.py)) modelgen/spec.py
MODELGEN_SRC := $(wildcard modelgen/*.py) $(COMMON_SRC)
LMI_SRC      := $(wildcard lmi/*.py) $(COMMON_SRC)
CODEGEN_SRC  := $(filter-out codegen/reference_np.py,$(wildcard codegen/*.py)) lmi/implemented.py lmi/sampled.py $(COMMON_SRC)
HARNESS_SRC  := harness/harness.c $(wildcard harness/*.py) codegen/functions.py codegen/reference.py $(COMMON_SRC)
# the experiment reads the seed's arm off modelgen, certifies the baselines with lmi, and runs the
# numpy twin of codegen: every stage's sources
EXPERIMENT_SRC := $(wildcard experiment/*.py modelgen/*.py lmi/*.py codegen/*.py) $(COMMON_SRC)
GEN          := generated/$(NAME)
# extra options of the experiment stage, e.g. EXPERIMENT_ARGS="--runs 20"
EXPERIMENT_ARGS ?=

# All or nothing: `make pipeline` runs the stage rules below through tsfuzzy/staging.py, in a copy of
# build/<name>/ and generated/<name>/ (build/.<name>.staging/, every file with its time, so the
# incremental rebuild decides there what it would in place), swapped into place only when every stage
# succeeded; a failed stage leaves both folders as they were, and `make pipeline` exits with that
# stage's code (each recipe writes it into the staging root's .exit-code: make alone would say 2).
# TSFUZZY_STAGE (set by tsfuzzy/staging.py) is that staging root: the recipes run there with the same
# relative paths; unset (make model, make design, ...), they run in place, each stage atomic on its own.
ST     := $(if $(TSFUZZY_STAGE),$(TSFUZZY_STAGE)/)
IN_ST  := $(if $(TSFUZZY_STAGE),cd '$(TSFUZZY_STAGE)' && )
ST_PY  := $(if $(TSFUZZY_STAGE),$(abspath $(PY)),$(PY))
ST_MODEL := $(if $(TSFUZZY_STAGE),$(or $(TSFUZZY_STAGE_MODEL),$(abspath $(MODEL))),$(MODEL))
STAGE_RC = $(if $(TSFUZZY_STAGE),|| { rc=$$?; echo $$rc > .exit-code; exit $$rc; })

# A URDF that the model file names ([robot] urdf = "...", relative to the model file): the model is
# rebuilt when it changes too.
MODEL_URDF := $(shell sed -n 's/^[[:space:]]*urdf[[:space:]]*=[[:space:]]*"\([^"]*\)".*/\1/p' $(MODEL) 2>/dev/null)
MODEL_DEPS := $(MODEL) $(wildcard $(if $(filter /%,$(MODEL_URDF)),$(MODEL_URDF),$(if $(MODEL_URDF),$(dir $(MODEL))$(MODEL_URDF))))

# Stage 1, modelgen: model file -> certified T-S descriptor model.
$(ST)$(BUILD)/model.json: $(MODEL_DEPS) $(MODELGEN_SRC) .venv/.installed
	@$(IN_ST)$(ST_PY) -m tsfuzzy validate $(ST_MODEL) $(STAGE_RC)
	@$(IN_ST)$(ST_PY) -m modelgen build $(ST_MODEL) --out $(BUILD) $(STAGE_RC)

# Stage 2, lmi: T-S model + [design] -> certified gains (design.json).
$(ST)$(BUILD)/design.json: $(ST)$(BUILD)/model.json $(LMI_SRC)
	@$(IN_ST)$(ST_PY) -m lmi $(BUILD)/model.json --out $(BUILD) $(STAGE_RC)

# Stage 3, codegen: design.json -> dependency-free C in generated/<name>/.
$(ST)$(GEN)/$(NAME).h: $(ST)$(BUILD)/design.json $(CODEGEN_SRC)
	@$(IN_ST)$(ST_PY) -m codegen $(BUILD)/design.json --out $(GEN) $(STAGE_RC)

# Stage 4, the C harness: closed loop for every controller -> report.json.
$(ST)$(BUILD)/report.json: $(ST)$(GEN)/$(NAME).h $(HARNESS_SRC)
	@$(IN_ST)$(ST_PY) -m harness $(BUILD)/design.json --generated $(GEN) $(STAGE_RC)

# Stage 5, the experiment: the certified design against both baselines (Tab. 1, figures, H-infinity,
# robustness, Monte Carlo; the seed paper's Tab. 1 beside it for the seed's arm).
$(ST)$(BUILD)/REPORT.md: $(ST)$(BUILD)/report.json $(EXPERIMENT_SRC)
	@$(IN_ST)$(ST_PY) -m experiment $(BUILD)/design.json --generated $(GEN) $(EXPERIMENT_ARGS) $(STAGE_RC)

model: $(BUILD)/model.json
design: $(BUILD)/design.json
code: $(GEN)/$(NAME).h
report: $(BUILD)/report.json
experiment: $(BUILD)/REPORT.md

pipeline: .venv/.installed
	@$(PY) -m tsfuzzy.staging $(NAME) --model $(MODEL) -- $(MAKE) --no-print-directory staged-pipeline
# what `make pipeline` runs in the staging root (in place when TSFUZZY_STAGE is unset)
staged-pipeline: $(ST)$(BUILD)/REPORT.md

check: .venv/.installed
	@$(PY) -m modelgen check $(MODEL)

test: .venv/.installed $(BUILD_STAMP)
	@$(PY) -m pytest

# Not the slow tests (pyproject.toml's `slow` marker: the install, the three-link arm, the BLAS-kernel
# reruns, the Dask cluster, the two-link syntheses, the sanitizer builds, the whole-pipeline atomicity
# runs): about 2.5 min (the shipped design's robust search and set certificate take 40 s of it, once),
# for the edit-test loop. `make test` (CI) before pushing.
test-fast: .venv/.installed
	@$(PY) -m pytest -m "not slow"

bench: .venv/.installed
	@$(PY) -m tests.bench

clean:
	rm -rf build
