# ballbot: every target builds .venv/ from pinned versions when it is missing.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: venv precompile system-deps js-deps test test-fast demo bench soak campaign clean

venv: $(STAMP)

# The network-namespace test (tests/test_netns.py) needs `ip` from iproute2. Install it when it
# is missing and we are root (CI is); otherwise that test reports what is missing.
system-deps:
	@command -v ip >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 \
	  && (apt-get update -qq && apt-get install -y -qq iproute2 >/dev/null) || echo "note: iproute2 missing"; }

PACKAGES := ballbot_msgs_py ballbot_sim ballbot_control ballbot_obstacles

# Each ROS package is installed editable (its console scripts land in .venv/bin), the way
# `colcon build --symlink-install` links a workspace.
$(STAMP): requirements.txt $(foreach p,$(PACKAGES),$(p)/setup.py) $(wildcard tools/tf2_msgs/*) \
		$(wildcard tools/tf2_msgs/msg/*)
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	# no tf2_msgs wheel exists: generate it with the rosidl wheels (docs/TF.md; skipped when the
	# system's tf2_msgs is importable)
	bash tools/tf2_msgs/build.sh $(VENV) build/tf2_msgs
	$(PY) -m pip uninstall --quiet -y ballbot 2>/dev/null || true
	$(foreach p,$(PACKAGES),$(PY) -m pip install --quiet --no-deps --config-settings editable_mode=compat -e ./$(p) &&) true
	@# hpipm + BLASFEO built for AVX2/FMA, which the NMPC calls directly (hpipm_binding auto);
	@# without them it calls CasADi's plugin, so a failure here only costs speed
	$(PY) -m ballbot_control.install_hpipm || echo "note: hpipm libraries not installed; the NMPC uses CasADi's hpipm plugin"
	@# Compile the CasADi functions of a default run into the user's cache (XDG_CACHE_HOME/ballbot)
	@# now, so the first run does not wait for the compiler; a failure only costs that wait later.
	$(PY) -m ballbot_control.precompile || echo "note: precompile failed; nodes compile on first use"
	@touch $(STAMP)

# Again after clearing the cache (or changing config/*.yaml): only missing functions are built.
precompile: $(STAMP)
	$(PY) -m ballbot_control.precompile

# Foxglove's own readers (npm packages of tests/js) for the bag and live-client tests; the tests
# skip with the reason when Node or npm is missing.
JS_DEPS := tests/js/node_modules/.package-lock.json
js-deps: $(JS_DEPS)
$(JS_DEPS): tests/js/package.json tests/js/package-lock.json
	@if command -v npm >/dev/null 2>&1; then npm ci --no-audit --no-fund --prefix tests/js; \
	  else echo "note: npm missing; the Foxglove tests will be skipped"; fi

test: $(STAMP) system-deps js-deps
	$(PY) -m pytest -q

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

demo: $(STAMP)
	$(PY) orchestrate.py demo --out out

bench: $(STAMP)
	$(PY) -m tests.bench --out out/bench.json

soak: $(STAMP)
	$(PY) -m tests.bench --soak --out out/soak.json

# The standard safety campaign (640 runs; resumable: run it again to continue).
campaign: $(STAMP)
	$(PY) orchestrate.py campaign config/campaigns/safety.yaml --out out/campaign

clean:
	rm -rf out .pytest_cache build *.egg-info
