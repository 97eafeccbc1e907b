"""A full disk is one line, and a failed step replaces none of its outputs (issue 30 item 5).

Before, ENOSPC was a 16-47-line traceback in collect, online and pretrain, and pretrain exited 1
after it had already replaced --out when only the loss figure failed. Now every atomic write
names its file and the errno (focus_drake.data.write_error), the command line prints any other
OS error of the machine as one line (focus_drake.errors.os_error_line), and pretrain's
checkpoint, history and figure are replaced together or not at all (data.staged_writes).
"""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from file_trees import tree_hash  # tests/support
from focus_drake.cli import main

FD = str(Path(sys.executable).parent / "focus-drake")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from focus_drake.runs.collect import collect_dataset

    root = tmp_path_factory.mktemp("disk")
    collect_dataset("source_rope", 2, root / "d", seed=2, actions_per_trajectory=3, progress=False)
    return root / "d"


def test_pretrain_replaces_nothing_when_its_figure_cannot_be_written(dataset, tmp_path, capsys, monkeypatch):
    out = tmp_path / "models" / "m.pt"
    argv = ["pretrain", "--data", str(dataset), "--out", str(out), "--epochs", "1", "--no-progress",
            "--hidden", "16,16"]
    assert main(argv) == 0  # the previous model, its history and figure
    before = tree_hash(out.parent)
    assert sorted(before) == ["m.history.json", "m.loss.png", "m.pt"]

    import focus_drake.data as data

    finish = data._finish

    def disk_full_at_the_figure(tmp, path):
        if Path(path).suffix == ".png":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        finish(tmp, path)

    monkeypatch.setattr(data, "_finish", disk_full_at_the_figure)
    capsys.readouterr()
    rc = main([*argv, "--seed", "7"])  # another model: it would replace all three files
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, lines
    assert lines[0] == (f"focus-drake pretrain: cannot write {out.parent / 'm.loss.png'}: No space left on "
                        "device (ENOSPC); it was not replaced (every write is whole or not at all)")
    # Nothing replaced, no temporary file left behind.
    assert tree_hash(out.parent) == before
    assert sorted(p.name for p in out.parent.iterdir()) == ["m.history.json", "m.loss.png", "m.pt"]


def test_an_os_error_of_the_machine_is_one_line(tmp_path, capsys, monkeypatch):
    """One that no atomic write caught (here: the first write of collect, made to fail as on a
    read-only mount) is one line naming the file, exit code 2; other OS errors keep their
    traceback."""
    from focus_drake.errors import os_error_line

    assert os_error_line(OSError(errno.EROFS, os.strerror(errno.EROFS), "read_only_mount/x")) == \
        "read_only_mount/x: Read-only file system (EROFS)"
    assert os_error_line(OSError(errno.ENOSPC, "x")) == "No space left on device (ENOSPC)"
    assert os_error_line(OSError(errno.ECONNREFUSED, "x")) is None
    import focus_drake.locks as locks

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(tmp_path / "d" / locks.LOCK_NAME))

    monkeypatch.setattr(locks.os, "ftruncate", read_only)
    capsys.readouterr()
    rc = main(["collect", "--scenario", "source_rope", "--trajectories", "1", "--out", str(tmp_path / "d"),
               "--no-progress"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and lines == [f"focus-drake collect: {tmp_path / 'd' / locks.LOCK_NAME}: Read-only file "
                                 "system (EROFS)"], lines


def test_collect_on_a_full_tmpfs_is_one_line_and_resumes_elsewhere(tmp_path):
    """A real full disk: collect into a 64 KiB tmpfs, mounted in a private mount namespace."""
    assert shutil.which("unshare") and shutil.which("mount"), "the test needs util-linux unshare and mount"
    small = tmp_path / "small"
    small.mkdir()
    unshare = ["unshare", "-m"] if os.geteuid() == 0 else ["unshare", "-r", "-m"]
    script = 'mount -t tmpfs -o size=64k none "$0" && exec "$@"'
    proc = subprocess.run([*unshare, "sh", "-c", script, str(small), FD, "collect", "--scenario", "source_rope",
                           "--trajectories", "40", "--actions", "3", "--out", str(small / "d"), "--no-progress"],
                          capture_output=True, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-3000:]
    assert lines[0].startswith(f"focus-drake collect: cannot write {small / 'd'}/"), lines
    assert "No space left on device (ENOSPC); it was not replaced" in lines[0], lines
    assert "Traceback" not in proc.stderr


def test_pretrain_into_a_full_tmpfs_is_one_line_and_leaves_nothing(tmp_path):
    """A real full disk at pretrain's outputs (no simulation: toy data): one line naming the
    file and ENOSPC, exit 2, and no temporary file left on the full file system."""
    from focus_drake.data import save_trajectory
    from toy_data import toy_trajectories

    assert shutil.which("unshare") and shutil.which("mount"), "the test needs util-linux unshare and mount"
    data = tmp_path / "toy"
    for k, t in enumerate(toy_trajectories(0, n_traj=3, steps=8)):
        save_trajectory(data, k, t["states"], t["actions"], t["contact"])
    small = tmp_path / "small"
    small.mkdir()
    unshare = ["unshare", "-m"] if os.geteuid() == 0 else ["unshare", "-r", "-m"]
    # The command, then what the full file system holds after it (listed inside the namespace).
    script = 'mount -t tmpfs -o size=16k none "$0" && "$@"; rc=$?; ls -A "$0" >&2; exit $rc'
    proc = subprocess.run([*unshare, "sh", "-c", script, str(small), FD, "pretrain", "--data", str(data),
                           "--out", str(small / "m.pt"), "--epochs", "1", "--hidden", "64,64", "--no-progress"],
                          capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    # (toy trajectories carry no scenario fingerprint: one warning line about the data)
    lines = [line for line in proc.stderr.strip().splitlines() if not line.startswith("focus-drake: warning:")]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-3000:]  # ls listed nothing
    assert lines[0].startswith(f"focus-drake pretrain: cannot write {small}/m."), lines
    assert lines[0].endswith("No space left on device (ENOSPC); it was not replaced (every write is whole or "
                             "not at all)"), lines
