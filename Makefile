# Two commands for a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint venv clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# the CPU wheel first: an unpinned torch would pull a multi-GB CUDA build
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[all,dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	mkdir -p out
	$(BIN)/pitfleet mine show moderate --test-set 1
	$(BIN)/pitfleet mine render moderate --test-set 1 -o out/moderate-1.png
	$(BIN)/pitfleet simulate --mine moderate --test-set 1 --hours 8 --seed 0 --json out/moderate-1-greedy.json \
		--render out/moderate-1-end.png
	$(BIN)/pitfleet evaluate --policy all --mine moderate --test-sets 1-3 --seeds 0-2 --hours 8 \
		--json out/moderate-dispatchers.jsonl --force

test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks scripts
	$(BIN)/mypy
	$(BIN)/pytest -q -n 2

clean:
	rm -rf $(VENV) out
