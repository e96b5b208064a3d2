# Two entry points do all set-up: `make demo` and `make test`.
# Both create (or refresh, when pyproject.toml or this file changed) a local virtual environment.
#
# TORCH picks the torch build installed before eyerl. The default names the release whose
# CPU wheel ships on our build machines; elsewhere pip takes that release from PyPI.
# Override with e.g. `make test TORCH='torch>=2.11'`.

VENV   ?= .venv
PYTHON ?= python3
TORCH  ?= torch==2.13.0
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.eyerl-installed

.PHONY: demo test lint pytest bench gpu-check clean

$(STAMP): pyproject.toml Makefile
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet "$(TORCH)"
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(PY) recipes/demo.py --out outputs/demo

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m mypy

pytest: $(STAMP)
	$(PY) -m pytest

test: lint pytest

bench: $(STAMP)
	$(PY) benchmarks/render.py

# The prepared GPU check (issue #18): at most 8 minutes on one GPU, results in outputs/gpu_check.
gpu-check: $(STAMP)
	$(PY) benchmarks/gpu_check.py --out outputs/gpu_check

clean:
	rm -rf $(VENV) outputs .pytest_cache .mypy_cache .ruff_cache
