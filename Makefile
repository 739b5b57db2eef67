# Quick start: `make demo` runs the main job, `make test` runs the tests.
# Both create the virtual environment .venv when it is missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test test-slow benchmark clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: $(VENV)/.installed
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

demo: $(VENV)/.installed
	$(BIN)/idwb demo

# The report test renders HTML in Debian's Chromium: installed here when missing
# (needs apt; without it that one test is skipped and says so).
test: $(VENV)/.installed-test
	@command -v chromium >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq chromium >/dev/null) \
		|| echo "make test: could not install chromium; the browser test will be skipped"
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

test-slow: $(VENV)/.installed-test
	$(BIN)/python -m pytest -m slow

benchmark: $(VENV)/.installed-test
	$(BIN)/python benchmarks/bench_build.py
	$(BIN)/python benchmarks/bench_freqresp.py
	$(BIN)/python benchmarks/bench_reference.py
	$(BIN)/python benchmarks/bench_diagnose.py
	$(BIN)/python benchmarks/bench_identify.py
	$(BIN)/python benchmarks/bench_identify_family.py
	$(BIN)/python benchmarks/bench_synthesis.py
	$(BIN)/python benchmarks/bench_blends.py
	$(BIN)/python benchmarks/bench_compleib.py

clean:
	rm -rf $(VENV) build *.egg-info
