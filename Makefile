# Two commands do all set-up on a fresh machine:
#   make reproduce   run the main job (paper reproduction) into results/
#   make test        run the test suite
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test reproduce bench clean-venv

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,nn,sweep,rig,docs]"
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

reproduce: $(STAMP)
	$(BIN)/nnilc-opt reproduce --out results

bench: $(STAMP)
	$(BIN)/nnilc-opt bench --json

clean-venv:
	rm -rf $(VENV)
