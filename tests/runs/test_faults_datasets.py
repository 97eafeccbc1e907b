"""Datasets are verified before anything trains on them (issue 30 item 3).

Before, `pretrain --data D` while `collect --out D` ran trained on 7 of 12 trajectories with
exit code 0 (manifest `complete: false`), and a deleted or a copied-and-renamed trajectory file
was accepted. Each case here is one stderr line, exit code 2, every file as it was; the library
(focus_drake.data.load_transitions) refuses the same folders.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from file_trees import tree_hash  # tests/support
from focus_drake.cli import main
from focus_drake.errors import UserError


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    from focus_drake.runs.collect import collect_dataset

    root = tmp_path_factory.mktemp("datasets")
    collect_dataset("source_rope", 3, root / "d", seed=1, actions_per_trajectory=3, progress=False)
    return root / "d"


@pytest.fixture
def data(template, tmp_path):
    d = tmp_path / "d"
    shutil.copytree(template, d)
    return d


def edit_manifest(d: Path, **changes) -> None:
    manifest = json.loads((d / "manifest.json").read_text())
    manifest.update(changes)
    (d / "manifest.json").write_text(json.dumps(manifest))


def run_pretrain(argv, capsys, tmp_path):
    capsys.readouterr()
    rc = main(["pretrain", *map(str, argv), "--out", str(tmp_path / "m.pt"), "--epochs", "1", "--no-progress"])
    return rc, capsys.readouterr().err.strip().splitlines()


def test_a_finished_collection_records_every_files_hash(template):
    from focus_drake.data import file_sha256

    manifest = json.loads((template / "manifest.json").read_text())
    assert manifest["complete"] is True and manifest["trajectories"] == 3
    assert manifest["files"] == {f"traj_{k:06d}.npz": file_sha256(template / f"traj_{k:06d}.npz")
                                 for k in range(3)}


def incomplete(d):
    edit_manifest(d, complete=False, requested_trajectories=12)
    return ["--data", d], ["an incomplete collection", "complete false, 3 of 12", "--resume"]


def deleted(d):
    (d / "traj_000001.npz").unlink()
    return ["--data", d], ["traj_000001.npz is missing", "1 of the 3 trajectories"]


def copied_in(d):
    shutil.copy(d / "traj_000000.npz", d / "traj_000003.npz")
    return ["--data", d], ["traj_000003.npz is not one of the 3 trajectories", "copied in"]


def edited(d):
    # A file changed since the collection (valid, finite, of the dataset's scenario): its hash.
    with np.load(d / "traj_000002.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["states"] = arrays["states"] + 1e-3
    np.savez(d / "traj_000002.npz", **arrays)
    return ["--data", d], ["traj_000002.npz: its content is not the one collected", "field 'files'"]


def copied_over(d):
    # A copy that replaces another file: the count is right, the hash is not.
    shutil.copy(d / "traj_000000.npz", d / "traj_000002.npz")
    return ["--data", d], ["traj_000002.npz: its content is not the one collected"]


def copied_in_counted(d):
    # A copy that the manifest counts (hand-edited, or a manifest of before 'files'): same content.
    shutil.copy(d / "traj_000000.npz", d / "traj_000003.npz")
    manifest = json.loads((d / "manifest.json").read_text())
    del manifest["files"]
    manifest.update(trajectories=4, requested_trajectories=4)
    (d / "manifest.json").write_text(json.dumps(manifest))
    return ["--data", d], ["traj_000003.npz: the same trajectory as", "traj_000000.npz", "a copy"]


def folder_twice(d):
    shutil.copytree(d, d.parent / "again")
    return ["--data", d, d.parent / "again"], ["again/traj_000000.npz: the same trajectory as"]


CASES = [incomplete, deleted, copied_in, edited, copied_over, copied_in_counted, folder_twice]


@pytest.mark.parametrize("case", CASES, ids=[c.__name__ for c in CASES])
def test_pretrain_refuses_a_dataset_that_is_not_whole(case, data, capsys, tmp_path):
    argv, words = case(data)
    before = tree_hash(tmp_path)
    rc, lines = run_pretrain(argv, capsys, tmp_path)
    assert rc == 2 and len(lines) == 1, lines
    for word in words:
        assert word in lines[0], (word, lines[0])
    assert tree_hash(tmp_path) == before and not (tmp_path / "m.pt").exists()
    # The library refuses it too (pretrain_from_folders, validate's and adapt's loads).
    from focus_drake.learning.workflow import load_folders

    with pytest.raises(UserError):
        load_folders([Path(a) for a in argv if a != "--data"])


def test_pretrain_refuses_a_dataset_that_collect_is_writing(data, capsys, tmp_path):
    code = ("import sys; from focus_drake.locks import FolderLock; "
            "lock = FolderLock(sys.argv[1], 'collect').acquire(); print('held', flush=True); sys.stdin.read()")
    proc = subprocess.Popen([sys.executable, "-c", code, str(data)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        rc, lines = run_pretrain(["--data", data], capsys, tmp_path)
    finally:
        proc.stdin.close()
        proc.wait(timeout=30)
    assert rc == 2 and len(lines) == 1, lines
    assert f"--data {data}: is being written by PID {proc.pid}" in lines[0], lines
    assert not (tmp_path / "m.pt").exists()


def test_a_whole_dataset_trains(data, capsys, tmp_path):
    rc, lines = run_pretrain(["--data", data], capsys, tmp_path)
    assert rc == 0, lines
    assert (tmp_path / "m.pt").exists()


def test_a_folder_without_a_manifest_is_checked_for_copies(data, tmp_path):
    from focus_drake.data import load_transitions, save_trajectory

    bare = tmp_path / "bare"
    for k in range(2):
        save_trajectory(bare, k, np.zeros((3, 2)) + k, np.zeros((2, 1)), np.zeros(2, bool))
    assert len(load_transitions(bare)) == 4
    shutil.copy(bare / "traj_000000.npz", bare / "traj_000007.npz")
    with pytest.raises(UserError, match="traj_000007.npz: the same trajectory as .*traj_000000.npz"):
        load_transitions(bare)


def test_a_collection_whose_files_vanish_is_not_complete(tmp_path, monkeypatch):
    """The campaign's collect: another process deleted trajectories under it, and it still wrote
    complete: true. Now the manifest counts what is on disk, and collect says what happened."""
    import focus_drake.runs.collect as collect

    original = collect._save

    def then_delete(out, k, traj, fingerprint):
        original(out, k, traj, fingerprint)
        if k == 1:
            (Path(out) / "traj_000000.npz").unlink()  # "deleted by another process"

    monkeypatch.setattr(collect, "_save", then_delete)
    with pytest.raises(UserError, match="1 trajectory files vanished during the collection .first "
                                        "traj_000000.npz; deleted by another process"):
        collect.collect_dataset("source_rope", 2, tmp_path / "d", seed=1, actions_per_trajectory=2,
                                progress=False)
    manifest = json.loads((tmp_path / "d" / "manifest.json").read_text())
    assert manifest["complete"] is False and manifest["trajectories"] == 1 and "files" not in manifest
