# Quick start: `make demo` and `make test` (each installs .venv on first use).
VENV   := .venv
STAMP  := $(VENV)/.installed
BIN    := $(VENV)/bin
OUT    ?= results/demo

.PHONY: demo test lint bench install clean

$(STAMP): pyproject.toml scripts/bootstrap.sh
	@bash scripts/bootstrap.sh

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/broccoli-jax demo --out $(OUT)

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check broccoli_jax tests

bench: $(STAMP)
	$(BIN)/broccoli-jax bench --render --io --json results/bench.json

clean:
	rm -rf $(VENV) results .pytest_cache
