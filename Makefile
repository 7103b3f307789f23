# Set-up and the two entry points of the README. Everything installs into .venv (ignored).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OFFLINE := HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 TRANSFORMERS_OFFLINE=1 WANDB_MODE=disabled

.PHONY: setup demo test bench-env clean

$(STAMP): pyproject.toml envs/lerobot_env_ldp/pyproject.toml policies/lerobot_policy_ldp/pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e envs/lerobot_env_ldp -e policies/lerobot_policy_ldp -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(OFFLINE) HF_HOME=$(CURDIR)/outputs/hf HF_LEROBOT_HOME=$(CURDIR)/outputs/hf/lerobot $(BIN)/ldp-hub demo

test: $(STAMP)
	rm -rf $(CURDIR)/.hf/test
	$(OFFLINE) HF_HOME=$(CURDIR)/.hf/test HF_LEROBOT_HOME=$(CURDIR)/.hf/test/lerobot $(BIN)/python -m pytest -n 2 -q

bench-env: $(STAMP)
	$(BIN)/ldp-hub bench-env

clean:
	rm -rf $(VENV) outputs .hf
