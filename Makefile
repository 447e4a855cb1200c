# remote_ros: the README's two commands are `make demo` and `make test`; both set up first.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
SOURCES := setup.py setup.cfg package.xml resource/remote_ros scripts/install_overlay.sh scripts/setup.bash \
	$(wildcard config/* launch/*)
# tf2_msgs has no wheel: generated from its .msg into the venv (never install/), ~30 s, once.
TF2_MSGS := scripts/build_tf2_msgs.sh scripts/tf2_msgs/package.xml scripts/tf2_msgs/CMakeLists.txt \
	scripts/tf2_msgs/msg/TFMessage.msg

.PHONY: setup test test-slow test-all demo lint clean ros2-tools

setup: $(VENV)/.requirements.stamp $(VENV)/.tf2_msgs.stamp install/.stamp

$(VENV)/.requirements.stamp: requirements.lock
	@test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --disable-pip-version-check -q -r requirements.lock
	@touch $@

$(VENV)/.tf2_msgs.stamp: $(VENV)/.requirements.stamp $(TF2_MSGS)
	bash scripts/build_tf2_msgs.sh
	@touch $@

install/.stamp: $(VENV)/.requirements.stamp $(SOURCES)
	bash scripts/install_overlay.sh
	@touch $@

# The real `ros2` command line and `ros2 launch`, built from ../shared/vendor/ros2-tools (test
# tools, upstream jazzy sources; built once, rebuilt when they change) into build/ros2-tools
# (git-ignored). The slow test test/test_ros2_launch.py uses them; without ../shared it is
# skipped and says so.
ROS2_TOOLS_SRC ?= ../shared/vendor/ros2-tools
ROS2_TOOLS := build/ros2-tools

ros2-tools: | $(VENV)/.requirements.stamp
	@if [ -f $(ROS2_TOOLS_SRC)/build.sh ]; then \
		$(MAKE) --no-print-directory $(ROS2_TOOLS)/.stamp; \
	else \
		echo "ros2-tools: $(ROS2_TOOLS_SRC) is absent; the real ros2 launch test will skip"; \
	fi

$(ROS2_TOOLS)/.stamp: $(ROS2_TOOLS_SRC)/build.sh $(wildcard $(ROS2_TOOLS_SRC)/*.tar.gz)
	rm -rf $(ROS2_TOOLS)
	bash $(ROS2_TOOLS_SRC)/build.sh $(CURDIR)/$(VENV)/bin/python $(ROS2_TOOLS)
	@touch $@

test: setup
	bash scripts/run_tests.sh --default-set

test-slow: setup ros2-tools
	bash scripts/run_tests.sh -m "slow"

test-all: setup ros2-tools
	bash scripts/run_tests.sh

demo: setup
	source install/setup.bash && python -m remote_ros.demo

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy remote_core msg_bridge remote_ros

clean:
	rm -rf build install $(VENV)
