# Quick start: `make demo`, `make test` (the fast tier) and `make check` (everything);
# each installs .venv on first use.
VENV   := .venv
STAMP  := $(VENV)/.installed
BIN    := $(VENV)/bin
OUT    ?= results/demo
# Test workers (pytest-xdist). Compiling is most of the suite's time and one XLA
# compile keeps one core busy, so two workers use a 2-core machine's second core.
JOBS   ?= 2

.PHONY: demo test check lint bench experiments install clean

$(STAMP): pyproject.toml scripts/bootstrap.sh
	@bash scripts/bootstrap.sh

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/broccoli-jax demo --out $(OUT)

# The fast tier: units, properties, PCL agreement, the CLI and API on tiny frames.
test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" -n $(JOBS) --dist worksteal

# Everything: the fast tier, the experiments' small settings, the notebooks, the
# README's tours run as written. What CI runs.
check: $(STAMP)
	$(BIN)/python -m pytest -q -n $(JOBS) --dist worksteal

lint: $(STAMP)
	$(BIN)/ruff check broccoli_jax tests experiments scripts

bench: $(STAMP)
	$(BIN)/broccoli-jax bench --render --io --json results/bench.json

# Every report in docs/results at the thesis's size (300 frames per preset), each
# overwriting its last: chapter 3 (~35 min on 2 cores), chapter 4 (3 x CNN_MINUTES +
# ~15 min, the mOSD CNN 2 x 10 min), chapter 5 (~75 min), past the thesis (~70 min plus
# 5 CNNs of CNN_MINUTES). Caches go to results/cache.
FRAMES ?= 300
CNN_MINUTES ?= 30
PY := $(BIN)/python -m experiments
experiments: $(STAMP)
	$(PY).table_3_2 --frames $(FRAMES)
	$(PY).table_3_2 --frames $(FRAMES) --methods oes fec --features vfh+shape
	$(PY).table_3_2 --frames $(FRAMES) --methods oes --realtime
	$(PY).table_3_2 --frames $(FRAMES) --methods oes --features points
	$(PY).table_3_2 --frames $(FRAMES) --methods oes --features points --realtime
	$(PY).table_3_3 --frames $(FRAMES)
	$(PY).table_3_3 --frames $(FRAMES) --methods oes fec --features vfh+shape
	$(PY).classifier_ceiling
	$(PY).soil_filter
	$(PY).out_of_range
	$(PY).fig_3_15
	$(PY).table_4 --frames $(FRAMES) --minutes $(CNN_MINUTES)
	$(PY).cnn_pooled --frames $(FRAMES) --minutes $(CNN_MINUTES) --tta
	$(PY).cnn_field_size --preset spain --frames $(FRAMES) 600 --minutes $(CNN_MINUTES) --tta
	$(PY).cnn_field_size --preset spain --frames $(FRAMES) --minutes $(CNN_MINUTES) --tta \
	    --decay-every 16 --crop 128 --batch 8 --head-crops 0.7 --name cnn_head_crops_spain
	$(PY).mosd --cnn-minutes 10
	$(PY).mosd --cnn-minutes 10 --support-plane 0.01
	$(PY).table_5 --frames $(FRAMES)
	$(PY).table_5 --frames $(FRAMES) --methods oes --reid-frames 20
	$(PY).table_5 --frames $(FRAMES) --methods oes --features vfh+shape
	$(PY).table_5 --frames $(FRAMES) --methods oes --features vfh+shape --reid-frames 20
	$(PY).table_5 --frames $(FRAMES) --methods oes --realtime
	$(PY).table_5 --frames $(FRAMES) --methods oes --features points
	$(PY).table_5 --frames $(FRAMES) --methods oes --features points --realtime
	$(PY).fig_5_5 --frames $(FRAMES)
	$(PY).tracker_speed
	$(PY).fit_tracker
	$(PY).soft_head
	$(PY).reid
	$(PY).harvest
	$(PY).harvest --diameter hull
	$(PY).harvest --fit-scale
	$(PY).motion3d

clean:
	rm -rf $(VENV) results .pytest_cache
