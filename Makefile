# Two commands on a fresh machine with Python 3.11 and make: `make demo`, `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export RERUN_ANALYTICS := false
export MPLBACKEND := Agg

.PHONY: demo test bench venv clean

$(PY):
	@test -n "$(PYTHON)" || { echo "make: no python3.11 or python3 on PATH (set PYTHON=...)"; exit 2; }
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(PY) pyproject.toml
	$(PY) -m pip install --quiet --upgrade pip
	@# setuptools warns at every editable install that a folder named as the package
	@# may take precedence over it: here that folder is the package itself
	PYTHONWARNINGS="ignore:Editable installation:UserWarning" $(PY) -m pip install --quiet -e '.[test,plots]'
	@# bytecode for the editable sources, as pip writes it for an installed package: where
	@# PYTHONDONTWRITEBYTECODE is set, every command would compile ~70 modules (~0.1 s)
	$(PY) -m compileall -q modarm modules tasks > /dev/null
	@touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	@$(VENV)/bin/modarm demo --out out
	@echo "next: $(VENV)/bin/modarm run arms/cap_opener.yaml sequences/cap_opening.yaml --rrd out/run.rrd"
	@echo "      (or . $(VENV)/bin/activate once, then modarm --help lists every command)"

test: $(STAMP)
	$(PY) -m pytest -q

# make bench [BASE=<commit> | BASE_TREE=<dir>] [QUICK=1] [ROUNDS=N]: docs/speed.md
bench: $(STAMP)
	$(PY) bench/run.py $(if $(BASE),--base $(BASE)) $(if $(BASE_TREE),--base-tree $(BASE_TREE)) \
		$(if $(QUICK),--quick) $(if $(ROUNDS),--rounds $(ROUNDS))

clean:
	rm -rf $(VENV) out build *.egg-info
