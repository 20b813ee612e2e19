# Every target bootstraps .venv by itself on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
ARGS ?=
# The suite runs on this many workers, each test module whole on one of them (its module fixtures,
# such as the browser tests' servers, and its order stay together). WORKERS=0 runs it in this process.
WORKERS ?= 2

.PHONY: serve test bench lint venv clean typecheck-tree mutation

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@# MAVProxy for the interop test, daemon mode only: its GUI dependencies are not needed.
	$(BIN)/python -m pip install --quiet --no-deps 'mavproxy==1.8.75'
	@touch $(STAMP)

# The compiled core (pliant/accel.py): the hot modules compiled with mypyc into the venv, rebuilt
# whenever one of them changes (a stale build is never used: the import checks every source's hash).
# Without a C compiler it records why, and everything runs interpreted.
CORE := $(VENV)/pliant-core/manifest.json
CORE_SRCS := pliant/accel.py control/_fast.py control/allocation.py control/coupling.py control/delta.py \
	control/folding.py control/pose.py control/step.py control/stiffness.py hardware/sim/creases.py \
	hardware/sim/simulator.py

$(CORE): $(STAMP) $(CORE_SRCS)
	$(BIN)/pliant core build

venv: $(STAMP) $(CORE)

serve: $(STAMP) $(CORE)
	$(BIN)/pliant serve $(ARGS)

test: $(STAMP) $(CORE)
	$(BIN)/python -m pytest -n $(WORKERS) --dist loadfile --durations=20 $(ARGS)

bench: $(STAMP) $(CORE)
	$(BIN)/python -m bench.run $(ARGS)

# Mutation testing of the safety modules (tests/mutation/cosmic-ray.toml; about an hour on one
# core; not part of `make test`). The report lists every surviving mutant: docs/mutation.md says why.
# It runs in a copy of the tree (.venv/mutation-tree): cosmic-ray mutates files in place.
mutation: $(STAMP)
	@$(BIN)/python -c "import cosmic_ray" 2>/dev/null || $(BIN)/python -m pip install --quiet 'cosmic-ray>=8.4'
	$(BIN)/python -m tests.mutation.named
	$(BIN)/python -m tests.mutation.run $(ARGS)

lint: $(STAMP) typecheck-tree
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

# The installed package's layout, as links, for mypy (it cannot follow the editable-install finder).
typecheck-tree:
	@mkdir -p .typecheck/pliant
	@cp pliant/__init__.py pliant/py.typed .typecheck/pliant/
	@for d in control hardware server web; do ln -sfn ../../$$d .typecheck/pliant/$$d; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache .typecheck
