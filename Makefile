# lerobot-mimicplay: one-command set-up. `make demo` and `make test` create .venv (Python 3.12)
# and install the project on first use; nothing else needs to be set by hand.
SHELL := /bin/bash
.DEFAULT_GOAL := help

VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
PYTEST_ARGS ?=
DEMO_ARGS ?=

.PHONY: help install demo test test-slow test-all bench clean

help:
	@echo "make demo       generate sim data, train both stages briefly, evaluate, print success rate"
	@echo "make test       the test suite (default, fast tests)"
	@echo "make test-slow  the slow tests only"
	@echo "make bench      the speed benchmarks (prints figures)"
	@echo "make install    create .venv with Python 3.12 and install the project into it"

$(PY):
	@interpreter=$$(tools/find_python312.sh) || exit 1; \
	echo "Creating $(VENV) with $$interpreter"; \
	"$$interpreter" -m venv $(VENV)

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	tools/ensure_gl.sh $(PY)
	tools/ensure_ffmpeg.sh $(PY)
	@touch $(STAMP)

install: $(STAMP)

demo: install  # make demo DEMO_ARGS=--fresh starts over
	$(PY) -m lerobot_mimicplay.scripts.demo $(DEMO_ARGS)

test: install
	$(PY) -m pytest -q $(PYTEST_ARGS); status=$$?; [ $$status -eq 5 ] && { echo "no tests collected"; exit 1; }; exit $$status

test-slow: install
	$(PY) -m pytest -q -m slow $(PYTEST_ARGS)

test-all: install
	$(PY) -m pytest -q -m "slow or not slow" $(PYTEST_ARGS)

bench: install
	@for script in benchmarks/bench_*.py; do echo "== $$script"; $(PY) $$script || exit 1; done

clean:
	rm -rf $(VENV) demo_output .pytest_cache
