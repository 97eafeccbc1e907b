"""The suite's own order (tests/conftest.py): the two workers take the files longest first, by
tests/file_seconds.json, and ``--write-file-seconds`` rewrites such a table after a run that passes."""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FILES = ["tests/rope/test_drake_users.py", "tests/runs/test_online.py", "tests/rope/test_clear_view.py"]


def pytest_(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *args],
                          capture_output=True, text=True, cwd=REPO, timeout=timeout)


def test_the_files_are_taken_longest_first():
    import tomllib

    # xdist takes the files in this order only with its own reordering (by number of tests) off
    addopts = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]["addopts"].split()
    assert {"--dist", "loadfile", "--no-loadscope-reorder"} <= set(addopts), addopts
    seconds = json.loads((REPO / "tests/file_seconds.json").read_text())
    assert all(f in seconds for f in FILES)
    out = pytest_("--collect-only", "-q", "-n", "0", *FILES)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    ids = [line for line in out.stdout.splitlines() if "::" in line]
    files = list(dict.fromkeys(i.split("::")[0] for i in ids))
    assert files == sorted(FILES, key=lambda f: (-seconds[f], f)), files  # ties: by path, as tests/conftest.py
    # each file's tests keep their own order (the order of its definitions)
    online = [i.split("::")[1] for i in ids if i.startswith("tests/runs/test_online.py")]
    assert online[0] == "test_mde_held_out_calibration" and len(online) > 10, online


def test_write_file_seconds_after_a_run_that_passes(tmp_path):
    table = tmp_path / "seconds.json"
    out = pytest_("-q", "-n", "1", "tests/core/test_random_action.py", "tests/core/test_stop_rule.py",
                  "--write-file-seconds", str(table))
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    written = json.loads(table.read_text())
    assert sorted(written) == ["tests/core/test_random_action.py", "tests/core/test_stop_rule.py"], written
    assert all(isinstance(v, float) and v >= 0 for v in written.values()) and written["tests/core/test_stop_rule.py"] > 0
    # a run of one file replaces that file's seconds and keeps the other's
    out = pytest_("-q", "-n", "0", "tests/core/test_random_action.py", "--write-file-seconds", str(table))
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    again = json.loads(table.read_text())
    assert sorted(again) == sorted(written) and again["tests/core/test_stop_rule.py"] == written["tests/core/test_stop_rule.py"]
    # a run that does not pass (here: no test selected, exit 5) leaves the table as it was
    before = table.read_text()
    out = pytest_("-q", "-n", "0", "tests/core/test_random_action.py", "-k", "no_such_test", "--write-file-seconds",
                  str(table))
    assert out.returncode == 5 and table.read_text() == before and sorted(p.name for p in tmp_path.iterdir()) == ["seconds.json"]
