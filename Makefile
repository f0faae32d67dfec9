# Development tasks for formation_control. See DEVELOPERS.md.

PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.stamp

# Every ROS process started from here discovers only this host and logs under out/.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_LOG_DIR := $(CURDIR)/out/ros_log
# Lets ament_index (get_package_share_directory, ros2 run) find the package in the venv.
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)$(if $(AMENT_PREFIX_PATH),:$(AMENT_PREFIX_PATH))

.PHONY: venv demo test check lint bench clean distclean

# ros_layout is idempotent and cheap; rerunning it keeps share/formation_control/config
# in step with config/ without reinstalling anything.
venv: $(STAMP)
	@$(VPY) -m formation_control.ros_layout --prefix $(VENV) >/dev/null

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	@if ! $(VPY) -c '' 2>/dev/null; then \
		if [ -e $(VENV) ]; then echo "$(VENV) is unusable, recreating it"; fi; \
		rm -rf $(VENV) && $(PYTHON) -m venv $(VENV); fi
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -r requirements.txt
	$(VPY) -m pip install --quiet --no-deps --no-build-isolation -e .
	$(VPY) -m formation_control.ros_layout --prefix $(VENV)
	@touch $@

demo: venv
	@mkdir -p $(ROS_LOG_DIR)
	$(VENV)/bin/formation-control demo --out out/demo

# the whole suite, then lint and the type checker
test: venv
	@mkdir -p $(ROS_LOG_DIR)
	$(VPY) -m pytest -q test
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

# quick iterations: everything but the tests marked slow (over ~5 s) or dds
check: venv
	@mkdir -p $(ROS_LOG_DIR)
	$(VPY) -m pytest -q -m "not slow and not dds" test

lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

bench: venv
	@mkdir -p $(ROS_LOG_DIR)
	$(VPY) bench/bench_engine.py

clean:
	rm -rf out build install log *.egg-info .pytest_cache .ruff_cache .mypy_cache .hypothesis
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
