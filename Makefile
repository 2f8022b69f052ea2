# forcedland — two entry points: `make demo` and `make test`. Both build the venv on first use.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed

.PHONY: install demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/forcedland demo

test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m mypy flight vision companion sitl
	$(PY) -m pytest -q -n auto --dist loadgroup --durations=25

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m mypy flight vision companion sitl

bench: $(STAMP)
	@for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
