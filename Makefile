# Quick start: `make demo`, `make test` (the fast tier) and `make check` (everything);
# each installs .venv on first use.
VENV   := .venv
STAMP  := $(VENV)/.installed
BIN    := $(VENV)/bin
OUT    ?= results/demo

.PHONY: demo test check lint bench experiments install clean

$(STAMP): pyproject.toml scripts/bootstrap.sh
	@bash scripts/bootstrap.sh

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/broccoli-jax demo --out $(OUT)

# The fast tier: units, properties, PCL agreement, the CLI and API on tiny frames.
test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

# Everything: the fast tier, the experiments' small settings, the notebooks, the
# README's tours run as written. What CI runs.
check: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check broccoli_jax tests experiments scripts

bench: $(STAMP)
	$(BIN)/broccoli-jax bench --render --io --json results/bench.json

# The chapter-3 and chapter-4 tables and figures at the thesis's size (300 frames per
# preset; ~35 min on 2 cores for chapter 3, plus 3 x CNN_MINUTES + ~15 min for the CNN
# and 2 x 10 min for the mOSD CNN, plus about 35 + 30 + 8 min for chapter 5, plus about 70 min
# past the thesis): results/table_3_2.md, table_3_3.md, fig_3_12.png, fig_3_15.md,
# table_4.md, fig_4_5.png, fig_4_8.png, mosd.md, mosd_plane.md, table_5.md, fig_5_5.png,
# tracker_speed.md, fit_tracker.md, soft_head.md, reid.md, harvest.md, harvest_hull.md,
# harvest_line.md, motion3d.md.
FRAMES ?= 300
CNN_MINUTES ?= 20
experiments: $(STAMP)
	$(BIN)/python experiments/table_3_2.py --frames $(FRAMES)
	$(BIN)/python experiments/table_3_3.py --frames $(FRAMES)
	$(BIN)/python experiments/fig_3_15.py
	$(BIN)/python experiments/table_4.py --frames $(FRAMES) --minutes $(CNN_MINUTES)
	$(BIN)/python experiments/mosd.py --cnn-minutes 10
	$(BIN)/python experiments/mosd.py --cnn-minutes 10 --support-plane 0.01
	$(BIN)/python experiments/table_5.py --frames $(FRAMES)
	$(BIN)/python experiments/fig_5_5.py --frames $(FRAMES)
	$(BIN)/python experiments/tracker_speed.py
	$(BIN)/python experiments/fit_tracker.py --frames $(FRAMES)
	$(BIN)/python experiments/soft_head.py --frames $(FRAMES)
	$(BIN)/python experiments/reid.py --frames $(FRAMES)
	$(BIN)/python experiments/harvest.py
	$(BIN)/python experiments/harvest.py --diameter hull
	$(BIN)/python experiments/harvest.py --fit-scale
	$(BIN)/python experiments/motion3d.py

clean:
	rm -rf $(VENV) results .pytest_cache
