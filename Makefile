# Every target bootstraps .venv by itself on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
ARGS ?=
# The suite runs on this many workers, each test module whole on one of them (its module fixtures,
# such as the browser tests' servers, and its order stay together). WORKERS=0 runs it in this process.
WORKERS ?= 2

.PHONY: serve test bench lint venv clean typecheck-tree

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@# MAVProxy for the interop test, daemon mode only: its GUI dependencies are not needed.
	$(BIN)/python -m pip install --quiet --no-deps 'mavproxy==1.8.75'
	@touch $(STAMP)

venv: $(STAMP)

serve: $(STAMP)
	$(BIN)/pliant serve $(ARGS)

test: $(STAMP)
	$(BIN)/python -m pytest -n $(WORKERS) --dist loadfile --durations=20 $(ARGS)

bench: $(STAMP)
	$(BIN)/python -m bench.run $(ARGS)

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
