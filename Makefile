# Set-up and entry points. `make demo` and `make test` work on a fresh machine:
# they create .venv, install the project and its dependencies, then run.
# Python 3.13 (the VFX Reference Platform CY2026 version; the bpy wheel that carries
# Storm is cp313 only): the first python3.13 that runs, on PATH or under pyenv.
PYTHON ?= $(shell for p in python3.13 $(HOME)/.pyenv/versions/3.13*/bin/python3.13 \
              /usr/local/bin/python3.13 /usr/bin/python3.13; do \
              "$$p" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 13))' \
              >/dev/null 2>&1 && { echo "$$p"; break; }; done)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench setup clean

setup: $(STAMP)

$(STAMP): pyproject.toml $(wildcard pipeline/core/_*.c)
	@if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then \
	    bash .ci/system-packages.sh; \
	fi
	@if [ -z "$(PYTHON)" ]; then \
	    echo "make: Python 3.13 not found (install it, e.g. pyenv install 3.13, or pass PYTHON=...)" >&2; \
	    exit 1; \
	fi
	@if [ -x $(PY) ] && ! $(PY) -c 'import sys; sys.exit(sys.version_info[:2] != (3, 13))'; then \
	    echo "make: $(VENV) is not Python 3.13; recreating it"; rm -rf $(VENV); \
	fi
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	$(VENV)/bin/staf compile-kernels
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/staf demo --out build/demo --overwrite

# pytest's exit code 5 (no tests collected) is a failure, not a pass.
test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; \
	exit $$rc

bench: $(STAMP)
	$(PY) benchmarks/bench_eq6.py
	$(PY) benchmarks/bench_capture.py
	$(PY) benchmarks/bench_brdf.py
	$(PY) benchmarks/bench_mitsuba.py
	$(PY) benchmarks/bench_storm.py
	$(PY) benchmarks/bench_coherence.py --quick
	$(PY) benchmarks/bench_instances.py
	$(VENV)/bin/staf bench fit --out build/bench-fit

clean:
	rm -rf $(VENV) build
