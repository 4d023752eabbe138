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

# Two workers, one torch thread each (tests/conftest.py): about half the serial time on 2 cores.
test: $(STAMP)
	$(PY) -m pytest -q -n 2

train: $(STAMP)
	$(PY) train.py $(ARGS)

bench: $(STAMP)
	$(PY) -m armnet_rl.lab.bench env
	$(PY) -m armnet_rl.lab.bench model

clean-venv:
	rm -rf $(VENV)

# The netx export in real Lava (lava-dl 0.6 in a Python 3.10 venv of its own, .venv-lava; never in
# .venv): trains a sigma_delta_netx policy briefly, or takes RUN=outputs/<run>, and writes
# <run>/lava_check.json. See tools/check_lava.sh.
.PHONY: check-lava
check-lava: $(STAMP)
	bash tools/check_lava.sh $(RUN)

# A one-node Slurm cluster on this machine (Debian's slurm-wlm and munge, installed when missing;
# needs root), a 2-job grid through hydra/launcher=slurm, and a requeued job that resumes from its
# checkpoint. Removes its daemons and files on exit. See tools/check_slurm.sh.
.PHONY: check-slurm
check-slurm: $(STAMP)
	bash tools/check_slurm.sh
