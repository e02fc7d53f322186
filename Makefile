# Two commands: `make demo` and `make test`. Each bootstraps a fresh machine by itself.
VENV    ?= .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.stamp-bootstrap
export MUJOCO_GL ?= egl
export PYTHONDONTWRITEBYTECODE = 1

.PHONY: demo test test-fast lint bench clean

$(STAMP): pyproject.toml scripts/bootstrap.sh
	scripts/bootstrap.sh $(VENV) "test,torch"
	touch $@

## demo: set up, run a simulated poking session, record it, estimate forces, print the scores
demo: $(STAMP)
	$(VENV)/bin/rig demo --out demo_out

## test: set up and run the whole test suite (slow end-to-end tests included) and the linters
test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports
	$(PY) -m pytest -q --doctest-modules drivers sim rig calibration surgemod
	$(PY) -m pytest -q

## test-fast: the suite without the tests marked slow
test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

## bench: the benchmarks in bench/ (not part of CI); the paper-size dataset one (20–30 min) runs alone:
##        $(PY) bench/bench_paper_dataset.py --out DIR
bench: $(STAMP)
	for b in bench/bench_*.py; do case $$b in *paper_dataset*) continue;; esac; \
	  echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) demo_out .pytest_cache .ruff_cache
