# Everything a fresh machine needs: `make demo` (the main job) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT := out
VARIANTS := baseline compliance state_conveying full

.PHONY: demo test bench bench-appl bench-sweep bench-verify bench-readers bench-export policies check-policies clean

$(STAMP): pyproject.toml setup.py
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --disable-pip-version-check -e '.[test,verify]'
	touch $(STAMP)

## demo: generate the paper's compliance model, solve it with the embedded solver, run a simulated user
demo: $(STAMP)
	mkdir -p $(OUT)
	$(BIN)/momdp-gen generate paper --variant compliance -o $(OUT)/compliance.pomdpx
	$(BIN)/momdp-gen solve $(OUT)/compliance.pomdpx --solver native -o $(OUT)/compliance.policy
	$(BIN)/momdp-run simulate $(OUT)/compliance.pomdpx $(OUT)/compliance.policy --hidden alpha=0,compliance=1 --human-script ccw

## test: the whole test suite
test: $(STAMP)
	$(BIN)/python -m pytest -q -rs tests

## bench: performance figures (printed, never asserted)
bench: $(STAMP)
	$(BIN)/python benchmarks/run.py
	$(BIN)/python benchmarks/web_load.py
	$(BIN)/python benchmarks/appl_compare.py
	$(BIN)/python benchmarks/verify.py
	$(BIN)/python benchmarks/evaluate_compare.py
	$(BIN)/python benchmarks/readers.py
	$(BIN)/python benchmarks/pomdp_export.py

## bench-appl: the embedded solver against APPL on ../shared/corpus and APPL's examples (MOMDP_POMDPSOL, MOMDP_APPL_EXAMPLES)
bench-appl: $(STAMP)
	$(BIN)/python benchmarks/appl_compare.py

## bench-sweep: the sweep figures alone (24 points on 1 and 2 local workers)
bench-sweep: $(STAMP)
	$(BIN)/python benchmarks/run.py sweep

## bench-verify: verify's steps (graph, closed loop, Storm) on the full variant at history 1 to 4
bench-verify: $(STAMP)
	$(BIN)/python benchmarks/verify.py

## bench-export: .pomdp exports beside their POMDPX and the format's lower bound, and reading them back (MOMDP_APPL_EXAMPLES)
bench-export: $(STAMP)
	$(BIN)/python benchmarks/pomdp_export.py

## bench-readers: each file reader on large inputs (RockSample_7_8 as POMDPX and flat, APPL .policy, .alpha)
bench-readers: $(STAMP)
	$(BIN)/python benchmarks/readers.py

## policies: rebuild policies/ (models, policies, graphs, audits of the paper's variants)
policies: $(STAMP)
	$(BIN)/python -m momdp_gen.rebuild policies

clean:
	rm -rf $(OUT) .pytest_cache
