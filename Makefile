# Everything a fresh machine needs: `make demo` (the main job) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT := out
VARIANTS := baseline compliance state_conveying full

.PHONY: demo test bytecode bench bench-appl bench-sweep bench-verify bench-readers bench-scale bench-export policies check-policies clean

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

## test: the whole test suite, on every core (pytest-xdist; 4.2-4.6 minutes on this 2-core machine on 17 December, up to 5.5 in its slow hours)
test: $(STAMP)
	$(BIN)/python -m pytest -q -rs -n auto --dist loadgroup tests

# the bytecode a wheel's install compiles: benchmarks time start-up as a user's install has it,
# also where PYTHONDONTWRITEBYTECODE is set (the interpreter then compiles every module on every start)
bytecode: $(STAMP)
	$(BIN)/python -m compileall -q momdp_gen cli external

## bench: performance figures (printed, never asserted)
bench: bytecode
	$(BIN)/python benchmarks/run.py
	$(BIN)/python benchmarks/web_load.py
	$(BIN)/python benchmarks/appl_compare.py
	$(BIN)/python benchmarks/verify.py
	$(BIN)/python benchmarks/evaluate_compare.py
	$(BIN)/python benchmarks/readers.py
	$(BIN)/python benchmarks/pomdp_export.py

## bench-appl: the embedded solver against APPL on ../shared/corpus, APPL's examples and other public models (MOMDP_POMDPSOL, MOMDP_APPL_EXAMPLES, MOMDP_BENCH_EXTRA; MOMDP_BENCH_QUICK=1 for 5 s only)
bench-appl: bytecode
	$(BIN)/python benchmarks/appl_compare.py

## bench-sweep: the sweep figures alone (24 points on 1 and 2 local workers)
bench-sweep: bytecode
	$(BIN)/python benchmarks/run.py sweep

## bench-verify: verify's steps (graph, closed loop, Storm) on the full variant at history 1 to 4
bench-verify: bytecode
	$(BIN)/python benchmarks/verify.py

## bench-export: .pomdp exports beside their POMDPX and the format's lower bound, and reading them back (MOMDP_APPL_EXAMPLES); the writers' memory on RockSample_7_8 flat (MOMDP_BENCH_FLAT)
bench-export: bytecode
	$(BIN)/python benchmarks/pomdp_export.py

## bench-readers: each file reader on large inputs (RockSample_7_8 as POMDPX and flat, APPL .policy, .alpha)
bench-readers: bytecode
	$(BIN)/python benchmarks/readers.py

## bench-scale: generate and solve the largest models (full at history 6 and 7, doors at 4): time, peak memory, bytes per state
bench-scale: bytecode
	$(BIN)/python benchmarks/scale.py

## policies: rebuild policies/ (models, policies, graphs, audits of the paper's variants)
policies: $(STAMP)
	$(BIN)/python -m momdp_gen.rebuild policies

clean:
	rm -rf $(OUT) .pytest_cache
