# Two commands for newcomers: `make demo` and `make test`. Both build .venv from nothing first.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: venv demo test bench lint clean

venv: $(STAMP)

$(STAMP): requirements.lock setup.py
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.lock
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $(STAMP)

demo: venv   # make demo TF=1: the camera pose from /tf + /tf_static instead of the pose topic
	$(PY) -m tgsformer_ros.cli demo $(if $(TF),--tf)

test: venv
	$(PY) -m pytest -q tests

bench: venv
	$(PY) benchmarks/bench_geometry.py

clean:
	rm -rf $(VENV) build *.egg-info
