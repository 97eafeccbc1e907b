"""A loop of symbolic links in a path flag is one line naming the flag (issue 30 items 6, 9).

Before: ``pretrain --out LOOP`` replaced the link with its checkpoint (exit 0), ``pretrain --out
LOOP/m.pt`` was a FileExistsError traceback, ``--scenario LOOP`` "not found", ``--data LOOP``
"dataset folder not found", ``collect``/``demo --out LOOP`` "exists and is not a folder". Each
now: exit code 2, one line, the links as they were, nothing written.
"""

from __future__ import annotations

import errno
import os

import pytest

from focus_drake.cli import main

CASES = {
    "pretrain --out L": ["pretrain", "--data", "{data}", "--out", "{loop}", "--epochs", "1"],
    "pretrain --out L/m.pt": ["pretrain", "--data", "{data}", "--out", "{loop}/m.pt", "--epochs", "1"],
    "pretrain --data L": ["pretrain", "--data", "{loop}", "--out", "{tmp}/m.pt", "--epochs", "1"],
    "collect --out L": ["collect", "--scenario", "source_rope", "--trajectories", "1", "--out", "{loop}"],
    "collect --scenario L": ["collect", "--scenario", "{loop}", "--trajectories", "1", "--out", "{tmp}/d"],
    "online --run L/r": ["online", "--run", "{loop}/r", "--iterations", "1"],
    "evaluate --run L": ["evaluate", "--run", "{loop}"],
    "demo --fresh --out L": ["demo", "--fresh", "--out", "{loop}"],
    "validate --config L": ["validate", "--config", "{loop}", "--out", "{tmp}/v"],
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_symlink_loop_is_one_line_naming_the_flag(tmp_path, capsys, case):
    loop, other = tmp_path / "loop", tmp_path / "other"
    loop.symlink_to(other)
    other.symlink_to(loop)
    data = tmp_path / "data"
    data.mkdir()
    argv = [a.format(loop=loop, tmp=tmp_path, data=data) for a in CASES[case]]
    flag_and_path = next(f"{argv[i - 1]} {a}" for i, a in enumerate(argv) if str(loop) in a)
    capsys.readouterr()
    rc = main(argv)
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and lines == [f"focus-drake {argv[0]}: {flag_and_path}: a loop of symbolic links "
                                 f"({os.strerror(errno.ELOOP)}, ELOOP); fix the link or give another path"], lines
    assert os.readlink(loop) == str(other) and os.readlink(other) == str(loop)  # not replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data", "loop", "other"]  # nothing written


def test_a_scenario_in_a_link_loop_is_named_so_where_no_flag_gives_it(tmp_path):
    """A run's config.json names its scenario; resolve_scenario_path says it is a loop, not
    "not found"."""
    from focus_drake.paths import resolve_scenario_path

    loop = tmp_path / "loop.yaml"
    loop.symlink_to(loop)
    with pytest.raises(FileNotFoundError, match="a loop of symbolic links"):
        resolve_scenario_path(loop)
