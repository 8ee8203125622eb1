# The two commands: `make demo` runs the main job, `make test` runs the test suite.
# Both create .venv/ on first use (about a minute) and reuse it afterwards.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Isolate DDS traffic to this machine so parallel runs and CI do not see each other.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_PYTHON_CHECK_FIELDS := 1
export RCUTILS_LOGGING_BUFFERED_STREAM := 1

.PHONY: demo test lint bench bags venv clean

venv: $(STAMP)

$(STAMP): requirements.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	# The repository itself on the venv's path (what an editable install does, minus the build).
	$(PY) -c 'import site, os; open(os.path.join(site.getsitepackages()[0], "calib3d_ros.pth"), "w").write(os.getcwd() + "\n")'
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m calib3d_ros demo

test: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider test

lint: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider test/test_flake8.py test/test_pep257.py

# The benchmarks compare against packages the library does not need (magcal, imucal, ...).
BENCH_STAMP := $(VENV)/.bench-installed

$(BENCH_STAMP): $(STAMP) bench/requirements-bench.txt
	$(PY) -m pip install --quiet --disable-pip-version-check -r bench/requirements-bench.txt
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(PY) bench/run_all.py

bags: $(STAMP)
	$(PY) -m calib3d_ros simulate --all-bags --output-dir bags

clean:
	rm -rf $(VENV) build install log
