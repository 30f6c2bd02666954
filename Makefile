# Two commands for a newcomer: `make run` and `make test`. Both create the environment when missing.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
OUT    ?= runs/quick

.PHONY: run test lint env clean readme

env: $(STAMP)

# torch is installed first and pinned: any later dependency asking for torch then finds it satisfied
# instead of pulling a multi-GB CUDA build.
$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev,ros]'
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/tipcast benchmark --profile quick --out $(OUT)

test: $(STAMP)
	$(VENV)/bin/ruff check src tests experiments
	$(PY) -m pytest

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests experiments

# A maintainer's step (not a `tipcast` command): the documents' results blocks re-rendered from docs/results/
# (tests/test_readme.py fails while one is out of date).
readme: $(STAMP)
	$(PY) -m tipcast.benchmark.readme .

clean:
	rm -rf $(VENV) runs
