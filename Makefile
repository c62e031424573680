# mrta_ros — two commands for a newcomer: `make run` and `make test`.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
# Pinned: an unpinned torch pulls a multi-GB CUDA build.
TORCH := torch==2.13.0
ROS := ros-jazzy-rclpy ros-jazzy-common-interfaces ros-jazzy-rmw-fastrtps-cpp
DEPS := numpy scipy numba==0.68.1 pyyaml jsonschema orjson==3.13.0 tqdm matplotlib mcap mcap-ros2-support rosbags==0.11.9 \
        pytest hypothesis setuptools wheel import-linter==2.17 ruff==0.17.7 mutmut==3.8.1
SOURCES := $(shell find mrta_ros mrta_msgs_py sim_node nav2_adapter config launch resource -type f \
             -not -path '*/__pycache__/*' 2>/dev/null) setup.py package.xml pyproject.toml

# Environment every rclpy process here needs: logs somewhere writable, DDS on
# loopback only, and the venv as an ament prefix (ros2 run / ament_index).
export ROS_LOG_DIR ?= $(CURDIR)/runs/ros_log
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_DOMAIN_ID ?= 42
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)$(if $(AMENT_PREFIX_PATH),:$(AMENT_PREFIX_PATH))
export PYTHONDONTWRITEBYTECODE := 1

# Optional extra: Ray, for --ray (core/parallel.py). ~250 MB and ~15 s to install here, so
# `make setup` / `make run` go without it; `make test` installs it (its Ray tests run in CI).
RAY := ray==2.60.0

.PHONY: setup setup-ray run lint test test-fast mutation bench clean viz-picture

setup: $(VENV)/.installed

$(VENV)/.deps: Makefile
	test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q $(TORCH) $(ROS) $(DEPS)
	touch $@

# Non-editable install, so data_files (ament marker, package.xml, config,
# lib/mrta_ros wrappers) land in the venv prefix. Re-runs on any source change.
$(VENV)/.installed: $(VENV)/.deps $(SOURCES)
	rm -rf build
	$(PIP) install -q --no-deps --no-build-isolation --force-reinstall .
	touch $@

setup-ray: $(VENV)/.ray

$(VENV)/.ray: $(VENV)/.deps
	$(PIP) install -q $(RAY)
	touch $@

run: setup
	$(VENV)/bin/mrta run

# Layering (import-linter contracts in pyproject.toml) and ruff; part of `make test`.
lint: setup
	$(VENV)/bin/lint-imports --no-cache
	$(VENV)/bin/ruff check --no-cache .

test: lint setup-ray
	cd test && MRTA_REQUIRE_RAY=1 ../$(PY) -m pytest -q -p no:cacheprovider $(PYTEST_ARGS)

test-fast: setup
	cd test && ../$(PY) -m pytest -q -p no:cacheprovider -m "not slow" $(PYTEST_ARGS)

# Mutation testing of the pure core (not part of `make test`: CPU-heavy, tens of minutes a
# module on 2 cores). MODULES: mutant-name globs, one module at a time; results stay in
# mutants/ (mutmut continues where it stopped) and `mutmut results` lists the survivors.
# Config: [tool.mutmut] in pyproject.toml. Report: docs/testing.md.
MODULES ?= mrta_ros.core.kinematics* mrta_ros.core.policies* mrta_ros.core.scenario* \
           mrta_ros.core.fleet* mrta_ros.core.faults* mrta_ros.core.env* mrta_msgs_py.records*
mutation: setup
	for m in $(MODULES); do nice -n 5 $(VENV)/bin/mutmut run "$$m" || exit 1; done
	$(VENV)/bin/mutmut results

bench: setup
	$(PY) bench/bench_decide.py

# docs/visualisation.md's picture: a recorded --fleet nav2 run (60 tasks, 6 robots) with the
# markers node, then /mrta/markers of one instant drawn with matplotlib. Starts rclpy nodes.
VIZ_DIR ?= runs/viz
viz-picture: setup
	rm -rf $(VIZ_DIR) && mkdir -p $(VIZ_DIR)
	$(PY) -c "from mrta_ros.core.scenario import generate_scenario as g; g(dist='gaussian', n_tasks=60, n_robots=6, seed=3).save('$(VIZ_DIR)/s60.json')"
	$(VENV)/bin/mrta-dispatcher --scenario $(VIZ_DIR)/s60.json --policy bfo --fleet nav2 --rtf 10 --markers \
	    --nav2-faults silent:r5@620 --record $(VIZ_DIR)/bag --timeout-s 600
	$(VENV)/bin/mrta-render-markers $(VIZ_DIR)/bag --at 660 --out docs/markers.png

clean:
	rm -rf build *.egg-info runs mutants
