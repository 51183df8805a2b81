# One command to set up and run the main job, one to run the tests (README "Quick start").
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.stamp-install
export OMP_WAIT_POLICY := PASSIVE
export PYOPENGL_PLATFORM := egl

.PHONY: setup demo test lint bench clean

# --no-compile, then the bytecode of only what the project imports (tools/compile_imports.py):
# pip alone compiles every file of every wheel, one at a time.
$(STAMP): pyproject.toml requirements-cpu.txt tools/compile_imports.py
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q --no-compile -r requirements-cpu.txt
	$(PY) -m pip install -q --no-compile -e ".[dev]"
	$(PY) tools/compile_imports.py
	touch $@

setup: $(STAMP)

# The main job on the shipped default: replay the sample recording with the shipped weights,
# writing every stage to a Rerun recording and an annotated MCAP.
demo: setup
	mkdir -p out/demo
	$(VENV)/bin/jenga-stream replay recordings/sample.mcap --rrd out/demo/sample.rrd \
		--mcap out/demo/sample_annotated.mcap --summary out/demo/summary.json --force \
		--sink-process

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

# ruff, then mypy beside pytest: one pytest worker a core (pytest-xdist; tests/conftest.py
# gives each its share of threads), mypy in the time the workers leave; its report follows
# pytest's, and either failing fails the target.
test: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	@$(VENV)/bin/mypy > $(VENV)/mypy.log 2>&1 & types=$$!; \
	$(VENV)/bin/pytest -q -n auto --dist worksteal; tests=$$?; \
	wait $$types; typed=$$?; echo "mypy:"; cat $(VENV)/mypy.log; \
	[ $$tests -eq 0 ] && [ $$typed -eq 0 ]

bench: setup
	$(PY) bench/generate.py

clean:
	rm -rf out .pytest_cache .mypy_cache .ruff_cache
