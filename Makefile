# Two entry points for a fresh machine: `make demo` and `make test`. Both create .venv first.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# the real ROS 2 Jazzy command line (ros2 run/param/topic/node, ros2 launch): no wheels exist, so
# its sources beside this repository are built into the venv (idempotent; its own stamp file)
# its sources lie in shared/ beside the checkout (../shared), or at /work/shared for a clone elsewhere
ROS2_CLI_INSTALLER ?= $(firstword $(wildcard ../shared/ros2-cli/install.sh /work/shared/ros2-cli/install.sh) \
                        ../shared/ros2-cli/install.sh)
ROS2_CLI := $(VENV)/opt/ros2-cli/.installed

.PHONY: setup demo reproduce compare sweep test test-unit bench clean
setup: $(STAMP) $(ROS2_CLI)

$(STAMP): requirements.txt setup.py package.xml
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -r requirements.txt
	$(VENV)/bin/pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

$(ROS2_CLI): $(ROS2_CLI_INSTALLER) | $(STAMP)
	$(ROS2_CLI_INSTALLER) $(VENV)

demo: setup
	$(VENV)/bin/svm_friction_pipeline --duration 20 --out out/demo --overwrite

reproduce: setup
	$(PY) -m svm_friction_ros.reproduce --out out/reproduction

compare: setup
	$(PY) -m svm_friction_ros.compare --out out/comparison

# the compensators under perturbed friction, gains and SVR settings, on a local Dask cluster
sweep: setup
	$(VENV)/bin/sweep_robustness --out out/sweep

# the process tests (marker `ros`, mostly waiting on processes) and the in-process rest run side by
# side, one per CPU: 7.5 min here instead of 8.8 one after the other; the in-process part's
# report is printed after the process tests'
test: setup
	@mkdir -p out
	@$(PY) -m pytest -m "not ros" --basetemp=out/pytest-unit -p no:cacheprovider \
	    > out/test-unit.log 2>&1 & unit=$$!; \
	$(PY) -m pytest -m ros -p no:cacheprovider; ros=$$?; \
	wait $$unit; unit_status=$$?; \
	echo "=== the tests that start no process (pytest -m 'not ros') ==="; cat out/test-unit.log; \
	test $$ros -eq 0 -a $$unit_status -eq 0

# the tests that start no process (pytest.ini's `ros` marker): a few minutes
test-unit: setup
	$(PY) -m pytest -m "not ros"

clean:
	rm -rf $(VENV) out build install log
