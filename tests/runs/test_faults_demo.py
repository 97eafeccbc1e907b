"""`demo --fresh` deletes only a demo's own outputs, and nothing another process holds.

Issue 30 item 1: `demo --fresh --out D` used to delete any folder D (with `collect --out D`
running it deleted the trajectories under the collection). Each refusal is one stderr line,
exit code 2, and leaves every file as it was. The demo's stages are replaced by a stub: what is
tested is what happens to --out before they start.
"""

from __future__ import annotations

import json
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import pytest

from file_trees import tree_hash  # tests/support
from focus_drake.cli import main


def run_cli(argv, capsys):
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err.strip().splitlines()


@pytest.fixture
def stages(monkeypatch):
    """The demo's stages replaced by a stub that records what --out held when they started."""
    import focus_drake.commands.demo as demo

    seen = []

    def stub(args):
        seen.append(sorted(p.name for p in Path(args.out).iterdir()))
        return 0

    monkeypatch.setattr(demo, "run_stages", stub)
    return seen


@contextmanager
def held_by_another_process(folder: Path, what: str = "collect"):
    """``folder``'s lock held by a child process (as a running collect or online holds it)."""
    code = ("import sys; from focus_drake.locks import FolderLock; "
            "lock = FolderLock(sys.argv[1], sys.argv[2]).acquire(); print('held', flush=True); "
            "sys.stdin.read()")
    proc = subprocess.Popen([sys.executable, "-c", code, str(folder), what], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        yield proc.pid
    finally:
        proc.stdin.close()
        proc.wait(timeout=30)


def demo_folder(root: Path) -> Path:
    """A demo's folder as the demo leaves it, plus a file of the user's (notes.txt)."""
    out = root / "demo"
    (out / "online_focus" / "iterations").mkdir(parents=True)
    (out / "online_focus" / "config.json").write_text(json.dumps({"config": {"scenario": "source_rope"}}))
    (out / "source_data").mkdir()
    (out / "source_data" / "manifest.json").write_text("{}")
    (out / "demo.json").write_text(json.dumps({"settings": {"scenario": "source_rope"}}))
    for name in ("evaluation.png", "episode_replay.html", "source_model.pt", "source_model.loss.png",
                 ".demo.json.x1y2.tmp"):
        (out / name).write_bytes(b"x")
    (out / "notes.txt").write_text("the user's own file\n")
    return out


def assert_refused(rc, lines, words):
    assert rc == 2, lines
    assert len(lines) == 1, lines
    for word in words:
        assert word in lines[0], (word, lines[0])


def test_fresh_refuses_a_folder_that_holds_no_demo(tmp_path, capsys, stages):
    home = tmp_path / "home"
    (home / "thesis").mkdir(parents=True)
    (home / "thesis" / "draft.tex").write_text("years of work\n")
    (home / "notes.txt").write_text("notes\n")
    before = tree_hash(home)
    rc, lines = run_cli(["demo", "--fresh", "--out", home], capsys)
    assert_refused(rc, lines, ["--fresh", str(home), "holds no demo (no demo.json", "notes.txt, thesis"])
    assert tree_hash(home) == before and not stages


@pytest.mark.parametrize("kind, files, words", [
    ("dataset", {"manifest.json": "{}", "traj_000000.npz": ""}, ["holds a dataset (manifest.json), not a demo"]),
    ("online run", {"config.json": "{}", "iterations/iteration_000.json": "{}"}, ["holds an online run"]),
])
def test_fresh_refuses_a_folder_of_another_kind(tmp_path, capsys, stages, kind, files, words):
    out = tmp_path / "d"
    for name, text in files.items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text(text)
    before = tree_hash(out)
    for argv in (["demo", "--fresh", "--out", out], ["demo", "--out", out]):
        rc, lines = run_cli(argv, capsys)
        assert_refused(rc, lines, ["--out", str(out), *words])
    assert tree_hash(out) == before and not stages


def test_fresh_refuses_a_dataset_that_collect_is_writing(tmp_path, capsys, stages):
    # The campaign's case: collect --out D running, demo --fresh --out D.
    out = tmp_path / "d"
    out.mkdir()
    (out / "traj_000000.npz").write_bytes(b"")
    before = tree_hash(out)
    with held_by_another_process(out, "collect"):
        rc, lines = run_cli(["demo", "--fresh", "--out", out], capsys)
    assert_refused(rc, lines, [str(out), "holds a dataset"])
    assert tree_hash(out) == before and not stages


@pytest.mark.parametrize("held", [".", "online_focus", "source_data"])
def test_fresh_refuses_a_demo_another_process_holds(tmp_path, capsys, stages, held):
    out = demo_folder(tmp_path)
    before = tree_hash(out)
    with held_by_another_process(out / held, "online") as pid:
        rc, lines = run_cli(["demo", "--fresh", "--out", out], capsys)
    flag = "--out" if held == "." else "--fresh"  # (another demo in --out; online or collect in a part)
    assert_refused(rc, lines, [flag, str(out / held), f"being written by PID {pid}"])
    assert tree_hash(out) == before and not stages


def test_a_second_demo_in_the_same_out_is_refused(tmp_path, capsys, stages):
    out = demo_folder(tmp_path)
    with held_by_another_process(out, "demo") as pid:
        rc, lines = run_cli(["demo", "--out", out, "--scenario", "source_rope"], capsys)
    assert_refused(rc, lines, [str(out), f"being written by PID {pid}"])
    assert not stages


def test_fresh_deletes_the_demos_outputs_and_nothing_else(tmp_path, capsys, stages):
    out = demo_folder(tmp_path)
    rc, lines = run_cli(["demo", "--fresh", "--out", out], capsys)
    assert rc == 0, lines
    # When the stages start, the user's file is all that is left (and the demo's lock file).
    assert stages == [[".focus_drake.lock", "demo.json", "notes.txt"]]
    assert (out / "notes.txt").read_text() == "the user's own file\n"
    assert json.loads((out / "demo.json").read_text())["settings"]["scenario"] == "target_rope_soft"


def test_fresh_accepts_a_demo_folder_written_before_demo_json(tmp_path, capsys, stages):
    out = tmp_path / "old_demo"
    (out / "online_focus" / "iterations").mkdir(parents=True)
    (out / "online_focus" / "config.json").write_text(json.dumps({"config": {"scenario": "source_rope"}}))
    (out / "evaluation.png").write_bytes(b"x")
    rc, lines = run_cli(["demo", "--fresh", "--out", out], capsys)
    assert rc == 0, lines
    assert stages == [[".focus_drake.lock", "demo.json"]]


def test_fresh_refuses_a_sub_folder_of_another_kind(tmp_path, capsys, stages):
    out = demo_folder(tmp_path)
    (out / "source_data" / "manifest.json").unlink()
    (out / "source_data" / "results.csv").write_text("the user's table\n")
    before = tree_hash(out)
    rc, lines = run_cli(["demo", "--fresh", "--out", out], capsys)
    assert_refused(rc, lines, ["--fresh", str(out / "source_data"), "is not the demo's dataset"])
    assert tree_hash(out) == before and not stages


def test_the_demo_shows_paths_relative_to_the_working_folder(tmp_path, monkeypatch):
    """demo.shown_path: inside the working folder relative (links as given, not followed),
    outside as given, and as given when the working folder is gone."""
    import os
    from pathlib import Path

    from focus_drake.commands.demo import shown_path

    (tmp_path / "work" / "real").mkdir(parents=True)
    (tmp_path / "work" / "lnk").symlink_to(tmp_path / "work" / "real")
    monkeypatch.chdir(tmp_path / "work")
    assert shown_path(Path("lnk") / "online_focus") == os.path.join("lnk", "online_focus")
    assert shown_path(tmp_path / "work" / "real" / "evaluation.png") == os.path.join("real", "evaluation.png")
    assert shown_path(tmp_path / "elsewhere.pt") == str(tmp_path / "elsewhere.pt")
    (tmp_path / "gone").mkdir()
    monkeypatch.chdir(tmp_path / "gone")
    (tmp_path / "gone").rmdir()
    assert shown_path(tmp_path / "x.pt") == str(tmp_path / "x.pt")
