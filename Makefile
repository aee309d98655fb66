# Quick start: `make demo` and `make test` (each installs .venv on first use).
VENV   := .venv
STAMP  := $(VENV)/.installed
BIN    := $(VENV)/bin
OUT    ?= results/demo

.PHONY: demo test lint bench experiments install clean

$(STAMP): pyproject.toml scripts/bootstrap.sh
	@bash scripts/bootstrap.sh

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/broccoli-jax demo --out $(OUT)

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check broccoli_jax tests experiments scripts

bench: $(STAMP)
	$(BIN)/broccoli-jax bench --render --io --json results/bench.json

# The chapter-3 tables and figures at the thesis's size (300 frames per preset; ~35 min
# on 2 cores): results/table_3_2.md, table_3_3.md, fig_3_12.png, fig_3_15.md, mosd.md.
FRAMES ?= 300
experiments: $(STAMP)
	$(BIN)/python experiments/table_3_2.py --frames $(FRAMES)
	$(BIN)/python experiments/table_3_3.py --frames $(FRAMES)
	$(BIN)/python experiments/fig_3_15.py
	$(BIN)/python experiments/mosd.py

clean:
	rm -rf $(VENV) results .pytest_cache
