"""Sizes that would exhaust the machine are refused before any work (issue 30 item 7).

Before, `collect --trajectories 1000000000` allocated 5.4 GB in 20 s, `--hidden 65536,65536`
tried 17 GB, and a `--seeds` range was built in memory whatever its length. Each case is one
stderr line, exit code 2, in well under a second, with nothing written.
"""

from __future__ import annotations

import os
import time

import pytest

from focus_drake.cli import main

MEMORY = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")  # layers of 8192 beyond half of it


@pytest.mark.parametrize("argv, words", [
    (["collect", "--scenario", "source_rope", "--trajectories", "1000000000"],
     "--trajectories: must be <= 100000, got 1000000000"),
    (["collect", "--scenario", "source_rope", "--trajectories", "2", "--actions", "10000000"],
     "--actions: must be <= 100000, got 10000000"),
    (["pretrain", "--data", "D", "--hidden", "65536,65536"], "--hidden: hidden sizes must be 1..8192"),
    (["pretrain", "--data", "D", "--hidden", ",".join(["8192"] * (2 + int(MEMORY / 2 / (16 * 8192 ** 2))))],
     "GB to train (float32 weights, gradients and Adam's two moments); this machine has"),
    (["validate", "--source-trajectories", "1000000"], "--source-trajectories: must be <= 100000"),
    (["sweep", "--scenario", "source_rope", "--pretrained", "source_rope", "--seeds", "0-4294967295"],
     "--seeds: '0-4294967295' makes more than 100000 numbers"),
], ids=["trajectories", "actions", "hidden-width", "hidden-memory", "validate-trajectories", "seeds-range"])
def test_a_size_beyond_the_machine_is_refused_before_any_work(argv, words, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = {"collect": ["--out", "d"], "pretrain": ["--out", "m.pt"], "validate": ["--out", "v"],
           "sweep": ["--root", "s"]}[argv[0]]
    (tmp_path / "D").mkdir()
    capsys.readouterr()
    t0 = time.perf_counter()
    rc = main([*argv, *out])
    seconds = time.perf_counter() - t0
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and words in lines[0], lines
    assert seconds < 20, seconds  # (before: 20 s and 5.4 GB for the trajectories alone)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["D"]
