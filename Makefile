# make reproduce : set up .venv (first time only) and reproduce the paper's simulation study into out/reproduce
# make test      : set up .venv (first time only) and run the test suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= out/reproduce

.PHONY: test reproduce bench setup clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@

setup: $(VENV)/.installed

test: $(VENV)/.installed
	$(PY) -m pytest -q

# out/reproduce is hydrolift's own output folder: --force lets a second `make reproduce` replace it.
reproduce: $(VENV)/.installed
	$(VENV)/bin/hydrolift reproduce --out $(OUT) --force

bench: $(VENV)/.installed
	$(VENV)/bin/hydrolift bench --json out/bench.json --force

clean:
	rm -rf $(VENV) out .pytest_cache
