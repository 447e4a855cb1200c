# remote_ros: the README's two commands are `make demo` and `make test`; both set up first.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
SOURCES := setup.py setup.cfg package.xml resource/remote_ros scripts/install_overlay.sh scripts/setup.bash
# tf2_msgs has no wheel: generated from its .msg into the venv (never install/), ~30 s, once.
TF2_MSGS := scripts/build_tf2_msgs.sh scripts/tf2_msgs/package.xml scripts/tf2_msgs/CMakeLists.txt \
	scripts/tf2_msgs/msg/TFMessage.msg

.PHONY: setup test test-slow test-all demo lint clean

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

test: setup
	bash scripts/run_tests.sh --default-set

test-slow: setup
	bash scripts/run_tests.sh -m "slow"

test-all: setup
	bash scripts/run_tests.sh

demo: setup
	source install/setup.bash && python -m remote_ros.demo

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy remote_core msg_bridge remote_ros

clean:
	rm -rf build install $(VENV)
