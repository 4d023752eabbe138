# One virtual environment for everything: `make test` and `make train` create it when missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: test train bench clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install -e '.[dev]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

train: $(STAMP)
	$(PY) train.py $(ARGS)

bench: $(STAMP)
	$(PY) -m armnet_rl.bench env
	$(PY) -m armnet_rl.bench model

clean-venv:
	rm -rf $(VENV)
