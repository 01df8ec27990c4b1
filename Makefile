# gatewayd — the two set-up commands are `make demo` and `make test`; everything they need is installed here.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
DEMO_SECONDS ?= 0
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: demo demo-devices test lint typecheck unit unit-asyncio deps venv bench install clean-demo deb test-deb

# A venv with the package and its test extras; rebuilt when pyproject.toml changes.
$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q -e '.[test]'
	touch $@

venv: $(BIN)/.installed

# Debian packages the tests use (gcc, socat, systemd-analyze), installed only when missing.
deps:
	tools/deps.sh

demo: venv
	DEMO_SECONDS=$(DEMO_SECONDS) tools/demo.sh

# The demo's devices and gatewayd without the demo's writers: for ROS nodes to command (docs/ros.md).
demo-devices: venv
	DEMO_WRITERS=0 DEMO_SECONDS=$(DEMO_SECONDS) tools/demo.sh

lint: venv
	$(BIN)/ruff check gatewayd tests tools

typecheck: venv
	$(BIN)/mypy

# An older eclipse-zenoh 1.x in a venv of its own, for tests/test_zenoh_crossversion.py (the ROS side of an
# rmw_zenoh release pinned to an older zenoh talks to ours); the test skips and says so if it cannot install.
OLD_ZENOH ?= 1.7.2
ZENOH_OLD_VENV := .venv-zenoh-$(OLD_ZENOH)
$(ZENOH_OLD_VENV)/.installed:
	( test -x $(ZENOH_OLD_VENV)/bin/python || $(PYTHON) -m venv $(ZENOH_OLD_VENV) ) && \
	  $(ZENOH_OLD_VENV)/bin/pip install -q 'eclipse-zenoh==$(OLD_ZENOH)' && touch $@ || \
	  echo "make: eclipse-zenoh $(OLD_ZENOH) did not install; the cross-version test will skip" >&2

# The whole suite runs once with every daemon on the default loop (--loop auto: uvloop, a dependency on Linux);
# the files whose tests start the daemon through tests/rig.py run a second time on asyncio's loop
# (GATEWAYD_TEST_LOOP, passed as --loop): pty readers, signals, to_thread, the CAN and zenoh threads, the capture
# stream. The second pass runs alongside the first (both mostly wait on devices, timers and subprocesses: about
# half a core each on the 2-core CI machine) and its output is printed after the first's; every test of both
# uses its own segment names, ports, ptys and temp dirs, so the two never share a resource.
DAEMON_TESTS := tests/test_daemon.py tests/test_rtu_daemon.py tests/test_bms_daemon.py tests/test_canopen_daemon.py \
	tests/test_dbc_daemon.py tests/test_zenoh_daemon.py tests/test_profiles_e2e.py tests/test_results.py \
	tests/test_hostile_shm.py tests/test_reload.py tests/test_metrics.py tests/test_device_task.py \
	tests/test_capture.py
ASYNCIO_PASS = GATEWAYD_TEST_LOOP=asyncio $(BIN)/pytest -q -p no:cacheprovider $(DAEMON_TESTS)

unit: venv deps $(ZENOH_OLD_VENV)/.installed
	@log=$$(mktemp); $(ASYNCIO_PASS) > $$log 2>&1 & second=$$!; \
	GATEWAYD_OLD_ZENOH_PYTHON=$$(test -f $(ZENOH_OLD_VENV)/.installed && echo $(CURDIR)/$(ZENOH_OLD_VENV)/bin/python) \
	  $(BIN)/pytest -q; first=$$?; \
	wait $$second; again=$$?; \
	echo "== the daemon-level tests again, on asyncio's loop (run alongside): $(ASYNCIO_PASS)"; cat $$log; rm -f $$log; \
	test $$first -eq 0 && test $$again -eq 0

# The daemon-level tests on asyncio's loop alone (what `make unit` runs after the whole suite).
unit-asyncio: venv deps
	$(ASYNCIO_PASS)

test: lint typecheck unit

bench: venv deps
	$(BIN)/python -m tools.bench

install:
	tools/install.sh

# The Debian package (docs/install.md, "Debian package"): dpkg-buildpackage on a copy of the tree under DEB_DIR,
# then lintian; the build tools are installed with apt-get when missing.
DEB_DIR ?= build/deb
deb:
	tools/deb/build.sh $(DEB_DIR)

# The package built, installed into a throwaway Debian 12 root (debootstrap), run there against a simulator and
# purged (tests/test_deb.py; minutes). The PyPI wheels the root installs offline are downloaded first.
# debootstrap and man-db (lexgrog) are installed with apt-get when missing.
test-deb: venv
	command -v debootstrap >/dev/null && command -v lexgrog >/dev/null || { apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends debootstrap man-db >/dev/null; }
	tools/deb/wheels.sh $(DEB_DIR)/wheels
	GATEWAYD_TEST_DEB=1 GATEWAYD_DEB_WHEELS=$(abspath $(DEB_DIR))/wheels $(BIN)/pytest -q tests/test_deb.py
