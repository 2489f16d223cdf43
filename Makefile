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

$(VENV)/.installed: requirements.txt setup.py
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -r requirements.txt
	$(VENV)/bin/pip install --quiet --no-deps -e .
	touch $@

venv: $(VENV)/.installed

study: venv
	$(VENV)/bin/delta-twin study --out $(OUT)

test: venv
	$(PY) -m pytest -q tests

benchmark: venv
	$(PY) -m delta_twin.benchmark --diagnose

clean:
	rm -rf $(VENV) build *.egg-info
