# Two commands matter: `make demo` and `make test`. Both build .venv themselves.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin

.PHONY: demo test test-lower bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test,sweep,ros,irsim,video,baselines,live]'
	touch $@ $(VENV)/.installed

demo: $(VENV)/.installed
	MPLBACKEND=Agg $(BIN)/formation-sim run --out out/demo

test: $(VENV)/.installed-test
	MPLBACKEND=Agg $(BIN)/pytest -q  # plain pytest: the suite must not need the root on sys.path

# The suite on the oldest versions pyproject.toml allows (constraints/lower-bounds.txt), in
# a venv of its own; it downloads them, so it needs the package index.
test-lower: pyproject.toml constraints/lower-bounds.txt
	rm -rf .venv-lower
	$(PYTHON) -m venv .venv-lower
	.venv-lower/bin/python -m pip install --quiet --upgrade pip
	.venv-lower/bin/python -m pip install --quiet -c constraints/lower-bounds.txt \
		-e '.[test,sweep,ros,irsim,video,baselines,live]'
	.venv-lower/bin/python -m pip list --format=freeze > .venv-lower/versions.txt
	MPLBACKEND=Agg .venv-lower/bin/python -m pytest -q -p no:cacheprovider

# about 11 minutes on 2 idle cores, BLAS on one thread (its threads busy-wait on shared
# cores); `make bench BENCH_ARGS=--quick` for a smoke run
bench: $(VENV)/.installed-test
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 MPLBACKEND=Agg \
		$(BIN)/python benchmarks/run.py $(BENCH_ARGS)

clean:
	rm -rf $(VENV) .venv-lower out .pytest_cache .hypothesis
