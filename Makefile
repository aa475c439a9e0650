# The README's two commands. Both bootstrap .venv themselves and are quiet when it is current.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench clean bytecode

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	@touch $(STAMP)

# Every diffbotd, diffbot-sim and test subprocess imports the project: compiled once here,
# not in each of them where PYTHONDONTWRITEBYTECODE is set (about 0.5 s a process).
bytecode: $(STAMP)
	@$(PY) -m compileall -q -j 0 controller diffbot_hw sim tools

demo: bytecode
	@$(PY) -m tools.demo $(if $(PORT),--port $(PORT))

# pytest-xdist, one worker a core: each compute-only test module is one group; the modules
# that run against the wall clock form one group, run one after another (tests/conftest.py).
test: bytecode
	@$(PY) -m pytest -q -n auto --dist loadgroup

lint: $(STAMP)
	@$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .

bench: $(STAMP)
	@for b in bench/[!_]*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
