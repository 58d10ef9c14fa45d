# Every target sets up its own virtual environment (.venv) on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
SAMPLE := sample_data/CaseSloshing_out
OUT    := out/sample

.PHONY: venv demo test lint bench sample-data clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,distributed]'
	@# numba compiles the kernels once, here rather than in the first `make demo` or test
	@# (cached beside the modules; docs/performance.md, "First run")
	$(BIN)/dsph-post run $(SAMPLE) --parts 0-1 -o $(VENV)/kernels-first-run
	rm -rf $(VENV)/kernels-first-run
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/dsph-post info $(SAMPLE)
	$(BIN)/dsph-post run $(SAMPLE) -o $(OUT)

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check dsph_post tests benchmarks
	$(BIN)/ruff format --check dsph_post tests benchmarks

bench: $(STAMP)
	$(BIN)/python -m benchmarks

sample-data: $(STAMP)
	$(BIN)/dsph-post synth sloshing --dp 0.004 --parts 10 --seed 1 -o $(SAMPLE) --overwrite

clean:
	rm -rf $(VENV) out .pytest_cache
