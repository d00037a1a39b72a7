# The two commands: `make demo` and `make test`. Both set everything up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test bench clean system

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "groundling needs Python >= 3.11")'
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test,view]"
	$(PY) -m services.perception.warmup
	@touch $(STAMP)

system:
	@bash deploy/bootstrap_system.sh

demo: $(STAMP)
	@bash deploy/bootstrap_system.sh
	$(VENV)/bin/groundling demo

test: $(STAMP)
	@bash deploy/bootstrap_system.sh --with-pcl-tools
	$(PY) -m pytest -q

bench: $(STAMP)
	@bash deploy/bootstrap_system.sh --with-pcl-tools
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
