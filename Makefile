# focus-drake: `make demo` runs the main job, `make test` runs the default test suite.
# Both create (or reuse) the local virtual environment .venv and install the pinned
# dependencies from requirements.lock first.
PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.focus_drake_installed
export DRAKE_ALLOW_NETWORK ?= meshcat

.PHONY: demo test test-fast test-all test-file-seconds bench install clean browser

install: $(STAMP)

$(STAMP): requirements.lock pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) (set PYTHON=...)"; exit 1; }
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/focus-drake demo

# The whole suite, tests marked `slow` included (CI runs this; nothing is skipped).
test: $(STAMP) browser
	$(PY) -m pytest -q

# While developing: everything but the tests marked `slow`.
test-fast: $(STAMP) browser
	$(PY) -m pytest -m "not slow" -q

test-all: test

# The whole suite, which then rewrites tests/file_seconds.json (each file's seconds): the order,
# longest first, in which the two workers take the files (tests/conftest.py). Run it idle.
test-file-seconds: $(STAMP) browser
	$(PY) -m pytest -q --write-file-seconds tests/file_seconds.json

# The benchmarks' optional baseline (pyproject.toml's `bench` extra, the same pin): OMPL's
# control RRT for benchmarks/planner_speed.py, which skips that figure without it.
BENCH_EXTRA := ompl==2.0.1

bench: $(STAMP)
	$(PY) -m pip install --quiet --disable-pip-version-check "$(BENCH_EXTRA)"
	@for b in benchmarks/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build dist *.egg-info

# The browser test (tests/rope/test_replay_browser.py) renders replays in headless Chromium and is
# never skipped: install Debian's chromium when it is missing (root, or sudo).
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || { \
	  echo "installing chromium (headless browser for tests/rope/test_replay_browser.py)"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq chromium; }
