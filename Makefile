# Every target bootstraps .venv by itself on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
ARGS ?=
# The suite runs on this many workers, each test module whole on one of them (its module fixtures,
# such as the browser tests' servers, and its order stay together). WORKERS=0 runs it in this process.
WORKERS ?= 2

.PHONY: serve test bench lint venv clean typecheck-tree mutation docs

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,docs]'
	@# MAVProxy for the interop test, daemon mode only: its GUI dependencies are not needed.
	$(BIN)/python -m pip install --quiet --no-deps 'mavproxy==1.8.75'
	@$(MAKE) --no-print-directory typecheck-tree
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

test: $(STAMP) $(CORE) typecheck-tree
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

# The documentation site, static, into site/ (offline; strict: a broken link or reference fails).
docs: $(STAMP) typecheck-tree
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict $(ARGS)

lint: $(STAMP) typecheck-tree
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

# The installed package's layout, as links, for mypy (it cannot follow the editable-install finder):
# `make lint` checks it, and a .pth in the venv shows it to mypy on any user's script (so `import
# pliant` resolves, typed). Every other program drops that path again at start-up (the .pth's import
# line keeps it only in mypy, which reads its search path from its own sys.path): at run time the
# editable install alone imports pliant.
TYPECHECK_PTH = "$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/pliant-typecheck.pth"
typecheck-tree:
	@mkdir -p .typecheck/pliant
	@for f in pliant/*.py pliant/py.typed; do ln -sfn ../../$$f .typecheck/pliant/$${f#pliant/}; done
	@for d in control hardware server web; do ln -sfn ../../$$d .typecheck/pliant/$$d; done
	@test ! -x $(BIN)/python || printf '%s\n' \
		'# for mypy: the link tree of the installed package (see the Makefile, typecheck-tree)' \
		"$(CURDIR)/.typecheck" \
		"import os, sys; sys.path[:] = [p for p in sys.path if p != '$(CURDIR)/.typecheck' or any(os.path.basename(a) in ('mypy', 'dmypy', 'pyinfo.py') for a in sys.orig_argv[1:3])]" \
		> $(TYPECHECK_PTH)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache .typecheck site
