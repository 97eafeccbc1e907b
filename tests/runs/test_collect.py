"""Data collection: deterministic, crash-safe, resumable, readable with numpy alone."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from focus_drake.runs.collect import collect_dataset
from focus_drake.data import list_trajectories, load_transitions


def _arrays(folder):
    return [dict(np.load(p)) for p in list_trajectories(folder)]


def test_same_seed_same_dataset_and_resume(tmp_path):
    a = collect_dataset("source_rope", 3, tmp_path / "a", seed=7, actions_per_trajectory=4, progress=False)
    b = collect_dataset("source_rope", 3, tmp_path / "b", seed=7, actions_per_trajectory=4, progress=False)
    assert a["transitions"] == b["transitions"] == 12
    for ta, tb in zip(_arrays(tmp_path / "a"), _arrays(tmp_path / "b")):
        for key in ("states", "actions", "contact", "settle_seconds", "settle_capped"):
            np.testing.assert_array_equal(ta[key], tb[key])
        # Every transition records its settle time: within [settle_time, settle_time_max].
        assert ta["settle_seconds"].shape == ta["contact"].shape
        assert np.all((ta["settle_seconds"] >= 0.3 - 1e-9) & (ta["settle_seconds"] <= 4.0 + 1e-9))
    assert "settle_seconds" in load_transitions(tmp_path / "a").extra
    # Another seed gives other data.
    collect_dataset("source_rope", 1, tmp_path / "c", seed=8, actions_per_trajectory=4, progress=False)
    assert not np.array_equal(_arrays(tmp_path / "c")[0]["actions"], _arrays(tmp_path / "a")[0]["actions"])

    # An interrupted run (here: the last file lost, a temporary file left behind) resumes to
    # exactly the uninterrupted dataset.
    (tmp_path / "a" / "traj_000002.npz").unlink()
    (tmp_path / "a" / ".traj_000002.partial.npz").write_bytes(b"half a file")
    with pytest.raises(FileExistsError, match="--resume"):
        collect_dataset("source_rope", 3, tmp_path / "a", seed=7, actions_per_trajectory=4, progress=False)
    with pytest.raises(ValueError, match="another scenario, seed"):
        collect_dataset("source_rope", 3, tmp_path / "a", seed=9, actions_per_trajectory=4,
                        progress=False, resume=True)
    m = collect_dataset("source_rope", 3, tmp_path / "a", seed=7, actions_per_trajectory=4,
                        progress=False, resume=True)
    assert m["complete"] and m["trajectories"] == 3
    for ta, tb in zip(_arrays(tmp_path / "a"), _arrays(tmp_path / "b")):
        np.testing.assert_array_equal(ta["states"], tb["states"])


def test_files_readable_with_numpy_alone(tmp_path):
    collect_dataset("source_rope", 1, tmp_path, seed=1, actions_per_trajectory=3, progress=False)
    code = (
        "import numpy as np, json, sys; z = np.load(sys.argv[1] + '/traj_000000.npz');"
        "assert z['states'].shape == (4, 81) and z['actions'].shape == (3, 6);"
        "assert z['contact'].dtype == bool; m = json.load(open(sys.argv[1] + '/manifest.json'));"
        "print(m['transitions'], m['versions']['drake'])"
    )
    out = subprocess.run([sys.executable, "-S", "-c", "import sys; sys.path[:0] = " +
                          repr([p for p in sys.path if "site-packages" in p]) + "; " + code,
                          str(tmp_path)], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["3", "1.51.1"]
    t = load_transitions(tmp_path)
    assert len(t) == 3 and np.array_equal(t.states[1:], t.next_states[:-1])
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["seed"] == 1 and manifest["complete"]


def test_cli_collect_and_record(tmp_path, capsys):
    from focus_drake.cli import main

    html = tmp_path / "replay.html"
    html.write_text("an older file")  # replaced: the trajectory ends before --record-actions (20)
    rc = main(["collect", "--scenario", "source_rope", "--trajectories", "1", "--actions", "2",
               "--out", str(tmp_path / "d"), "--record", str(html), "--no-progress"])
    assert rc == 0
    text = html.read_text()
    assert text.startswith("<!DOCTYPE html>") or "<html" in text[:500]
    assert "rope" in text and len(text) > 10000
    # The replay line says how long it plays, as plan's and view's (2 actions of the source scene).
    found = re.search(rf"^replay: {re.escape(str(html))} \(([0-9.]+) s; open it as replay.html#t=end",
                      capsys.readouterr().out, re.M)
    assert found and float(found.group(1)) > 0, found
    # A resumed collection that was complete collects nothing, so it records nothing: it says so
    # (it used to print the replay line for a file it never wrote).
    again = tmp_path / "again.html"
    assert main(["collect", "--scenario", "source_rope", "--trajectories", "1", "--actions", "2", "--resume",
                 "--out", str(tmp_path / "d"), "--record", str(again), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert not again.exists() and "replay: " not in out, out
    assert f"no replay written to {again}: every trajectory was already in {tmp_path / 'd'}" in out, out
    # A bad --trajectories is refused with a message, not a traceback.
    assert main(["collect", "--scenario", "source_rope", "--trajectories", "0",
                 "--out", str(tmp_path / "e")]) == 2
    assert main(["collect", "--scenario", "nope.yaml", "--trajectories", "1",
                 "--out", str(tmp_path / "f")]) == 2


def test_parallel_workers_give_the_same_dataset(tmp_path):
    collect_dataset("source_rope", 2, tmp_path / "one", seed=4, actions_per_trajectory=3, progress=False)
    m = collect_dataset("source_rope", 2, tmp_path / "two", seed=4, actions_per_trajectory=3,
                        progress=False, workers=2)
    assert m["trajectories"] == 2 and m["transitions"] == 6
    for ta, tb in zip(_arrays(tmp_path / "one"), _arrays(tmp_path / "two")):
        np.testing.assert_array_equal(ta["states"], tb["states"])


def test_collect_and_its_workers_never_import_torch(tmp_path):
    """Collection needs no model: neither the command nor its two workers import torch, whose
    import is most of a worker's start (docs/threads.md: the thread policy sets the variables
    torch would read, and does not import it). Python's own import log (PYTHONPROFILEIMPORTTIME,
    which spawned workers inherit) shows every module each process imported."""
    fd = str(Path(sys.executable).parent / "focus-drake")
    out = subprocess.run([fd, "collect", "--scenario", "source_rope", "--trajectories", "2", "--actions", "2",
                          "--workers", "2", "--out", str(tmp_path / "d"), "--no-progress"],
                         capture_output=True, text=True, timeout=300, env={**os.environ, "PYTHONPROFILEIMPORTTIME": "1"})
    assert out.returncode == 0, out.stderr[-3000:]
    imported = [line.rsplit("|", 1)[1].strip() for line in out.stderr.splitlines() if line.startswith("import time:")]
    # the command and each worker imported the collection module: the log covers all three
    assert imported.count("focus_drake.runs.collect") == 3, imported.count("focus_drake.runs.collect")
    assert "torch" not in imported and not any(m.startswith("torch.") for m in imported)
    assert len(list_trajectories(tmp_path / "d")) == 2
