# Two entry points: `make demo` (the main job) and `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
TORCH_SPEC ?= torch==2.13.0
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup demo test lint bench mutate clean clean-cache

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# CPU build of torch first, so that no dependency pulls a CUDA build.
	$(PY) -m pip install --quiet "$(TORCH_SPEC)"
	$(PY) -m pip install --quiet -e ".[dev,deploy,ray,humans,minari,rl]"
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/megadagger reproduce --profile quick --out results/quick --resume

test: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests bench scripts examples

bench: $(STAMP)
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done

# Mutation testing with mutmut (slow; not part of CI; docs/testing.md). MUTATE: mutant-name globs
# (default: the four modules of the documented run); the tests are set in [tool.mutmut].
MUTATE ?= megadagger.il.conflict* megadagger.il.data_filter* megadagger.il.gate* \
	megadagger.scenarios.overtaking*
mutate: $(STAMP)
	rm -rf mutants
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 NUMBA_NUM_THREADS=1 nice -n 15 \
		$(VENV)/bin/mutmut run --max-children 1 $(foreach m,$(MUTATE),'$(m)')
	$(PY) scripts/mutation_score.py --survivors

# numba caches compiled kernels per source file; after editing a kernel that others call, drop them
clean-cache:
	find src -name '*.nbi' -delete -o -name '*.nbc' -delete

clean:
	rm -rf $(VENV) results .pytest_cache mutants
