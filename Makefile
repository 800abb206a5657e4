# spc: set-up, tests and the experiments. `make help` lists the targets.
# On a fresh machine with only python3, `make reproduce` and `make test` do all set-up.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
SPC    := $(BIN)/spc
STAMP  := $(VENV)/.installed
DATA   := data
REPORTS :=
# results depend on the code too: a changed source file reruns the stages (each stage
# also checks the code hash in its manifest before skipping itself)
SOURCES := $(shell find spc_cli -name '*.py' 2>/dev/null)
# (stages skip themselves unless a computing module changed; see artifacts.code_hash)

.DEFAULT_GOAL := help
.PHONY: help venv test test-all lint smoke reproduce bench mutate clean

help: ## list the targets
	@grep -hE '^[a-zA-Z_-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-12s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@

venv: $(STAMP) ## create .venv and install the package with its dev extra

TEST_SHARDS ?= 2
test: $(STAMP) ## run the fast test suite (includes the smoke pipeline) in TEST_SHARDS processes at once
	$(BIN)/python -m tests.support.shards $(TEST_SHARDS)

test-all: $(STAMP) ## run every test, including the slow end-to-end ones
	$(BIN)/pytest -q -m ""

lint: $(STAMP) ## ruff (checks and format) on the package and the tests, mypy on the package
	$(BIN)/ruff check spc_cli tests
	$(BIN)/ruff format --check spc_cli tests
	$(BIN)/mypy

smoke: $(STAMP) ## the whole pipeline on configs/smoke.yaml (seconds)
	$(SPC) run --config configs/smoke.yaml --seeds 0 --out $(DATA)/smoke/report

include pipelines/experiment.mk
# longest experiment first, so the short linear jobs fill the second core at the end
include pipelines/quadrotor.mk
include pipelines/linear.mk
include pipelines/gym.mk

# two seeds at a time on two cores; --output-sync keeps each stage's log lines together
JOBS ?= 2
reproduce: $(STAMP) ## run every experiment in pipelines/ and write reports/
	@mkdir -p $(DATA); start=$$(date +%s); \
	$(MAKE) --no-print-directory --jobs=$(JOBS) --output-sync=target $(REPORTS) && \
	echo $$(( $$(date +%s) - start )) > $(DATA)/reproduce_wall_s.txt

bench: $(STAMP) ## time the hot paths side by side; writes reports/bench/ (run after reproduce for stage times)
	$(BIN)/python -m tests.support.benchmarks --out reports/bench

MUTMUT := $(VENV)/.mutmut
$(MUTMUT): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[dev,mutate]'
	touch $@

MODULES  ?= all
BUDGET_S ?= 3600
mutate: $(MUTMUT) ## mutation testing of the core (mutmut, not in CI); MODULES=lq,sysid BUDGET_S=3600; writes reports/mutation/
	@$(BIN)/python -m tests.support.mutation --modules '$(MODULES)' --budget-s '$(BUDGET_S)'

clean: ## remove data/ and the venv (reports/ is committed output and stays)
	rm -rf $(DATA) $(VENV) .pytest_cache .ruff_cache mutants
