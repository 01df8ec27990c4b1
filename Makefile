# gatewayd — the two set-up commands are `make demo` and `make test`; everything they need is installed here.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
DEMO_SECONDS ?= 0
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: demo test lint typecheck unit deps venv bench install clean-demo

# A venv with the package and its test extras; rebuilt when pyproject.toml changes.
$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q -e '.[test]'
	touch $@

venv: $(BIN)/.installed

# Debian packages the tests use (gcc, socat, systemd-analyze), installed only when missing.
deps:
	tools/deps.sh

demo: venv
	DEMO_SECONDS=$(DEMO_SECONDS) tools/demo.sh

lint: venv
	$(BIN)/ruff check gatewayd tests tools

typecheck: venv
	$(BIN)/mypy

unit: venv deps
	$(BIN)/pytest -q

test: lint typecheck unit

bench: venv deps
	$(BIN)/python -m tools.bench

install:
	tools/install.sh
