# make reproduce : set up .venv (first time only) and reproduce the paper's simulation study into out/reproduce
# make test      : set up .venv (first time only) and run the test suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= out/reproduce

.PHONY: test lint test-explore reproduce bench setup clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@

setup: $(VENV)/.installed

# ruff (pyflakes, pycodestyle, import order, bugbear) and mypy on src/: configured in pyproject.toml
lint: $(VENV)/.installed
	$(VENV)/bin/ruff check src tests
	$(VENV)/bin/mypy

# lint first, then every test and the docstring examples of src/ (pyproject.toml: testpaths, --doctest-modules),
# in TEST_WORKERS pytest processes (pytest-xdist; a test file stays in one process, with its module
# fixtures), and the slowest tests listed at the end
TEST_WORKERS ?= 2
test: lint
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=15

# the property tests with fresh random examples (make test draws the same ones every run)
test-explore: $(VENV)/.installed
	HYPOTHESIS_PROFILE=explore $(PY) -m pytest -q $(addprefix tests/,test_adrac.py test_config_errors.py test_io.py test_plant.py test_reference.py test_valve.py)

# out/reproduce is hydrolift's own output folder: --force lets a second `make reproduce` replace it.
reproduce: $(VENV)/.installed
	$(VENV)/bin/hydrolift reproduce --out $(OUT) --force

bench: $(VENV)/.installed
	$(VENV)/bin/hydrolift bench --json out/bench.json --force

clean:
	rm -rf $(VENV) out .pytest_cache
