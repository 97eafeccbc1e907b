"""A run's config.json with a key given twice is refused on resume, in one line (issue 30 item 4).

Before, ``json.loads`` kept the last value: a second ``"seed"`` in config.json silently changed
the resumed run.
"""

from __future__ import annotations

import pytest

from file_trees import tree_hash  # tests/support
from focus_drake.cli import main


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.loop import OnlineRun

    run = tmp_path_factory.mktemp("json_run") / "run"
    OnlineRun(run, OnlineConfig(scenario="source_rope", pretrained="source_rope", iterations=2,
                                episodes_per_iteration=1))
    return run


def test_resume_refuses_a_config_with_a_key_given_twice(run_dir, capsys):
    path = run_dir / "config.json"
    text = path.read_text()
    assert text.count('"seed": 0') == 1
    path.write_text(text.replace('"seed": 0', '"seed": 0,\n    "seed": 5', 1))
    before = tree_hash(run_dir)
    capsys.readouterr()
    rc = main(["online", "--run", str(run_dir), "--resume", "--no-progress"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, lines
    assert str(path) in lines[0] and "key 'seed' given twice in one object" in lines[0], lines
    assert tree_hash(run_dir) == before
