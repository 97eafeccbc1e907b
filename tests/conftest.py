import os
import signal
import sys
from pathlib import Path

import pytest

# Meshcat may serve on localhost; nothing may be downloaded.
os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")

# Helper modules shared by the test folders (tests/support: toy data, synthetic MDE problems)
# are imported by name.
SUPPORT = Path(__file__).resolve().parent / "support"
sys.path.insert(0, str(SUPPORT))

# No test may touch files outside the checkout and the temporary folders (the next machine has
# none of this one's data folders): tests/support/path_guard records what a test process, or
# any Python subprocess it starts, opens outside them, and the test fails naming the paths.
sys.path.insert(0, str(SUPPORT / "path_guard"))
import sitecustomize as path_guard  # noqa: E402  (tests/support/path_guard, not the site's)

CHECKOUT = str(Path(__file__).resolve().parents[1])

# The Ctrl-C tests send SIGINT to the commands they start. A suite started in the background by a
# non-interactive shell (`make test &` in a script) begins with SIGINT ignored, and an ignored
# signal stays ignored across fork and exec, so every command would ignore the Ctrl-C and the
# tests would fail on exit code 0. The session takes Python's own handler back; a handled (not
# ignored) signal is reset to the default by exec, so the commands start as from a terminal.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_configure(config):
    import tempfile

    log = Path(tempfile.mkdtemp(prefix="focus_drake_path_guard_")) / "outside.log"
    log.touch()
    config._path_guard = path_guard.install(CHECKOUT)
    config._path_guard_log = log
    os.environ[path_guard.LOG_ENV] = str(log)
    os.environ[path_guard.ROOT_ENV] = CHECKOUT
    os.environ["PYTHONPATH"] = os.pathsep.join(
        [str(SUPPORT / "path_guard")] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])


def pytest_unconfigure(config):
    # The log's folder is this process's own (the controller and each xdist worker make one): it
    # goes when the process's tests are done, or every run would leave one in /tmp per process.
    log = getattr(config, "_path_guard_log", None)
    if log is not None:
        import shutil

        shutil.rmtree(log.parent, ignore_errors=True)


def _outside_paths(config, since: int) -> list[str]:
    """The outside paths recorded since the log held ``since`` bytes (this process's, then the
    subprocesses')."""
    with open(config._path_guard_log, "rb") as f:
        f.seek(since)
        logged = f.read().decode(errors="replace").splitlines()
    return config._path_guard.seen + logged


def _fail_on_outside_paths(config, since: int, phase: str) -> None:
    found = _outside_paths(config, since)
    if found:
        pytest.fail(f"the test touched paths outside the checkout and the temporary folders ({phase}; the "
                    "next machine will not have them): " + "; ".join(found[:10]), pytrace=False)


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_setup(item):
    item.config._path_guard.seen.clear()
    item._path_guard_since = item.config._path_guard_log.stat().st_size
    yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    """The test fails (not only errors) when its fixtures or its body touched an outside path."""
    outcome = yield
    found = _outside_paths(item.config, item._path_guard_since)
    if found and outcome.excinfo is None:
        outcome.force_exception(pytest.fail.Exception(
            "the test touched paths outside the checkout and the temporary folders (the next machine will "
            "not have them): " + "; ".join(found[:10]), pytrace=False))
    item.config._path_guard.seen.clear()
    item._path_guard_since = item.config._path_guard_log.stat().st_size


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item):
    yield
    if hasattr(item, "_path_guard_since"):
        _fail_on_outside_paths(item.config, item._path_guard_since, "in its teardown")


@pytest.fixture(scope="session")
def small_rope_model(tmp_path_factory) -> Path:
    """A small rope dynamics model pre-trained for real (hidden 64x64, 5 epochs) on 3 source_rope
    trajectories of 10 actions (seed 0), which are at ``small_rope_model.parent / "source"``.

    Made once per session: the online, sweep and reliability tests all start runs from it, and
    each module collecting and training its own cost the suite a station build, a collection and
    a pre-training per module. Read it, never write next to it (each test's run goes to its own
    tmp_path)."""
    from source_models import small_source_model

    return small_source_model(tmp_path_factory.mktemp("small_rope_model"), trajectories=3, actions=10,
                              hidden=(64, 64), epochs=5)


# Without this, `make test` would run tests/core twice: in its workers, and again in the
# pydrake-blocked interpreter of test_no_pydrake.py::test_every_core_test_passes_without_pydrake,
# which runs every other test of tests/core and fails naming any that did not pass. When that
# test is selected, the other core tests are deselected, so they run once, in the stricter
# interpreter, and that test checks that each one it took over passed there. Without it (a file
# of tests/core, or `make test-fast`, which leaves out the slow blocked run) they run as usual.
BLOCKED_RUN = "tests/core/test_no_pydrake.py::test_every_core_test_passes_without_pydrake"


# The order in which the two workers take the files. pytest-xdist (--dist loadfile) hands a
# worker its next file when it is nearly out of tests, in the order of this list, so a long file
# that happens to come last keeps one worker busy while the other has nothing left. The files go
# longest first instead (pyproject.toml turns off xdist's own order, by number of tests): their
# seconds in a whole run are in tests/file_seconds.json (`make test-file-seconds` rewrites it; a
# file it does not list counts as the median of those it does, as do the files of tests/core,
# which a whole run leaves to the blocked run). The order within a file stays, and -n 0 follows
# the same order. A session fixture's cost is charged to the first file that used it.
FILE_SECONDS = Path(__file__).resolve().parent / "file_seconds.json"


def pytest_addoption(parser):
    parser.addoption("--write-file-seconds", metavar="PATH", default=None,
                     help="after a run that passes, write each test file's seconds (setup, call and teardown "
                          "of its tests) to PATH as json, the order tests/conftest.py gives the workers; files "
                          "already in PATH that this run did not run keep theirs (give it a whole run)")


def _longest_files_first(items):
    import json
    import statistics

    try:
        seconds = json.loads(FILE_SECONDS.read_text())
    except (OSError, ValueError):  # no table (or a broken one): the order is only slower, never wrong
        seconds = {}
    default = statistics.median(seconds.values()) if seconds else 0.0
    index = {id(item): i for i, item in enumerate(items)}
    items.sort(key=lambda item: (-seconds.get(_file(item.nodeid), default), _file(item.nodeid), index[id(item)]))


def _file(nodeid: str) -> str:
    """The test file of a node id (``tests/x/test_y.py::test_z[...]``), the table's key."""
    return nodeid.split("::", 1)[0]


@pytest.hookimpl(trylast=True)  # after -k and -m have deselected what they leave out
def pytest_collection_modifyitems(config, items):
    _longest_files_first(items)
    _run_core_tests_once(config, items)


def _run_core_tests_once(config, items):
    if not any(item.nodeid == BLOCKED_RUN for item in items):
        return
    core = [item for item in items
            if item.nodeid.startswith("tests/core/") and not item.nodeid.startswith("tests/core/test_no_pydrake.py")]
    if not core:
        return
    config._core_tests_run_blocked = sorted(item.nodeid for item in core)
    moved = set(config._core_tests_run_blocked)
    items[:] = [item for item in items if item.nodeid not in moved]
    config.hook.pytest_deselected(items=core)
    if hasattr(config, "workeroutput"):  # an xdist worker: tell the controller, which prints the line
        config.workeroutput["core_tests_run_blocked"] = len(core)


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):  # xdist's controller, as each worker ends
    moved = getattr(node, "workeroutput", {}).get("core_tests_run_blocked")
    if moved:
        node.config._core_tests_run_blocked_count = moved


def pytest_runtest_logreport(report):  # in xdist's controller too: whether the blocked run ran, and how it ended
    if report.nodeid == BLOCKED_RUN and report.when == "call":
        BLOCKED_RUN_OUTCOME.append(report.outcome)
    FILE_SECONDS_RUN[_file(report.nodeid)] = FILE_SECONDS_RUN.get(_file(report.nodeid), 0.0) + report.duration


FILE_SECONDS_RUN: dict[str, float] = {}


def pytest_sessionfinish(session, exitstatus):
    path = session.config.getoption("--write-file-seconds")
    if not path or hasattr(session.config, "workerinput") or exitstatus != 0 or not FILE_SECONDS_RUN:
        return  # the controller writes, after a run that passed and ran tests
    import json

    from focus_drake.data import atomic_write_json

    try:
        table = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        table = {}
    table.update({k: round(v, 1) for k, v in FILE_SECONDS_RUN.items()})
    atomic_write_json(Path(path), table)


BLOCKED_RUN_OUTCOME: list[str] = []


def pytest_terminal_summary(terminalreporter, config):
    moved = getattr(config, "_core_tests_run_blocked_count", None) or len(getattr(config, "_core_tests_run_blocked", []))
    if not moved:
        return
    if BLOCKED_RUN_OUTCOME:
        terminalreporter.write_line(
            f"tests/core: {moved} tests ran once, in the pydrake-blocked interpreter of {BLOCKED_RUN} "
            f"({BLOCKED_RUN_OUTCOME[-1]}; not counted in the line below; that test fails naming any of them "
            "that did not pass)")
    else:
        terminalreporter.write_line(
            f"tests/core: {moved} tests were left to {BLOCKED_RUN}, which did not run in this session "
            "(-x, --lf?): `pytest tests/core -m 'not slow'` runs them")
