# Two commands do all set-up on a fresh machine (see README):
#   make study   -> the study on the built-in robot, end to end (results in results/)
#   make test    -> the test suite
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= results
# DDS stays on loopback by default (see config/fastdds_localhost.xml); export these to opt in to a LAN.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export FASTDDS_DEFAULT_PROFILES_FILE ?= $(CURDIR)/config/fastdds_localhost.xml
export MPLBACKEND ?= Agg

.PHONY: study test benchmark venv clean

# the package is installed as a wheel, not editable: only a real install puts the executables in
# <prefix>/lib/delta_twin and the ament index marker where `ros2 run` looks (data_files)
PACKAGE_FILES := $(shell find delta_twin config scripts resource -type f -not -name '*.pyc') setup.py setup.cfg package.xml

$(VENV)/.requirements: requirements.txt
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -r requirements.txt
	touch $@

# after the install, the compiled analysis's kernels are compiled once (about a minute, cached by numba beside the
# installed module; run from /tmp so that the installed package is the one imported, not this source tree)
$(VENV)/.installed: $(VENV)/.requirements $(PACKAGE_FILES)
	$(VENV)/bin/pip install --quiet --no-deps --force-reinstall .
	rm -rf build *.egg-info
	cd /tmp && $(abspath $(PY)) -m delta_twin.study.compile_kernels
	touch $@

venv: $(VENV)/.installed

study: venv
	$(VENV)/bin/delta-twin study --out $(OUT)

# The ROS tests first, in a pytest process of their own: they time message arrivals against the wall
# clock. Run after the other 350 tests in one process (a clean clone, 2026-12-20), a rigid twin's ticks
# came three times later than when they run alone (median 36 ms against 8-12 ms; CI failed on 50.8 ms);
# the cause was not found (a subset of the heavy tests before them did not reproduce it). Both parts always run.
# The rest on every core (pytest-xdist), one test file per worker so that a file's module fixtures (the
# independent engine's runs) are made once; BLAS single-threaded so two workers do not oversubscribe two cores.
# One process for all of it took 77 minutes on a 2-core machine (2026-12-21), near CI's 90-minute limit.
# --durations lists the slowest tests in the log: where to cut next.
# (the tests import this source tree, whose compiled kernels numba caches beside it: compiled first, once)
test: venv
	$(PY) -m delta_twin.study.compile_kernels
	$(PY) -m pytest -q tests/ros; ros=$$?; \
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(PY) -m pytest -q -n auto --dist loadfile --durations=25 \
	    tests --ignore=tests/ros; rest=$$?; \
	exit $$(( ros != 0 ? ros : rest ))

benchmark: venv
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(PY) -m delta_twin.study.benchmark --diagnose --study --sweep

clean:
	rm -rf $(VENV) build *.egg-info
