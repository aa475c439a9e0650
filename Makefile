# The README's two commands. Both bootstrap .venv themselves and are quiet when it is current.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	@$(PY) -m tools.demo $(if $(PORT),--port $(PORT))

# pytest-xdist, one worker a core: each compute-only test module is one group; the modules
# that run against the wall clock form one group, run one after another (tests/conftest.py).
test: $(STAMP)
	@$(PY) -m pytest -q -n auto --dist loadgroup

lint: $(STAMP)
	@$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .

bench: $(STAMP)
	@for b in bench/[!_]*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
