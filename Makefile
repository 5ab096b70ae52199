PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test demo lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# torch first, pinned: a bare or ranged torch would pull a multi-GB CUDA build.
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

test: $(STAMP) lint
	$(BIN)/python -m pytest -q -m "not slow"

demo: $(STAMP)
	$(BIN)/ust-bench demo

bench: $(STAMP)
	$(BIN)/python benchmarks/prepare_apolloscape.py
	$(BIN)/python benchmarks/prepare_argoverse.py
	$(BIN)/python benchmarks/prepare_ngsim.py
	$(BIN)/python benchmarks/train_throughput.py
	$(BIN)/python benchmarks/latency.py
	$(BIN)/python benchmarks/map_recall.py

clean:
	rm -rf $(VENV) .ust_bench_cache runs results
