# Two commands for a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test docs lint venv clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# the CPU wheel first: an unpinned torch would pull a multi-GB CUDA build
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[all,dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	mkdir -p out runs
	$(BIN)/pitfleet mine show moderate --test-set 1
	$(BIN)/pitfleet mine render moderate --test-set 1 -o out/moderate-1.png
	# every suite at the smoke budget (under 5 minutes on 2 cores), resumable: run it again to continue
	$(BIN)/pitfleet reproduce --budget smoke --out runs/demo $$(test -e runs/demo/dispatchers.jsonl && echo --resume)
	@echo "the report: runs/demo/report.html (and runs/demo/report.md)"

test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks scripts
	$(BIN)/mypy
	$(BIN)/pytest -q -n 2

docs: $(STAMP)
	# the measured tables of docs/results, rebuilt from the rows committed under docs/results/data
	$(BIN)/pitfleet report --docs

clean:
	rm -rf $(VENV) out runs/demo
