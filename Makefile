# Two commands do all set-up on a fresh machine:
#   make reproduce   run the main job (paper reproduction) into results/
#   make test        run the test suite
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test test-portable test-noavx512 test-noavx2 test-loaded reproduce bench clean-venv

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,nn,sweep,rig,docs]"
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" -n 2

# the suite as another CPU of this kind runs it, and under load (tests/portability.py says how):
# test-portable runs the three one after the other
test-portable: $(STAMP)
	$(BIN)/python tests/portability.py all

test-noavx512: $(STAMP)
	$(BIN)/python tests/portability.py noavx512

test-noavx2: $(STAMP)
	$(BIN)/python tests/portability.py noavx2

test-loaded: $(STAMP)
	$(BIN)/python tests/portability.py load

reproduce: $(STAMP)
	$(BIN)/nnilc-opt reproduce --out results

bench: $(STAMP)
	$(BIN)/nnilc-opt bench --json

clean-venv:
	rm -rf $(VENV)
