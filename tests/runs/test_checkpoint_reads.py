"""A checkpoint a user names is read from disk once in the command's own process
(focus_drake.learning.checkpoint_reads): the command-line check loads it in full, and the
command's own loads reuse what the check read, each a copy. Counted by wrapping ``torch.load``."""

from __future__ import annotations

import collections
from pathlib import Path

import pytest
import torch

from focus_drake.cli import main
from focus_drake.domains.base import get_domain
from focus_drake.learning import checkpoint_reads
from focus_drake.learning.checkpoint import load_dynamics, save_dynamics
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.mde.config import MDEConfig
from focus_drake.learning.mde.estimator import ModelDeviationEstimator

ROPE = get_domain("rope")


class Stop(Exception):
    """Raised where the test has seen enough of a command (before any real work)."""


@pytest.fixture()
def files(tmp_path):
    # With metadata: a load without a copy of it would hand every model the same dict.
    model = save_dynamics(DynamicsModel(ROPE, DynamicsConfig(hidden=(8,))), tmp_path / "model.pt",
                          metadata={"note": "x"})
    mde = ModelDeviationEstimator(ROPE, MDEConfig(use_voxels=False)).save(tmp_path / "mde.pt")
    return model, mde


@pytest.fixture()
def reads(monkeypatch):
    """{resolved path: how many times torch.load read it}."""
    counts = collections.Counter()
    real = torch.load

    def counting(f, *args, **kwargs):
        counts[str(Path(f).resolve())] += 1
        return real(f, *args, **kwargs)

    monkeypatch.setattr(torch, "load", counting)
    return counts


def _stop(*args, **kwargs):
    raise Stop


def test_plan_reads_each_checkpoint_once(files, reads, monkeypatch):
    """plan: the check loads --model and --mde in full, then the command plans with them; each
    file read once (before: the check read each twice and the command twice again)."""
    import focus_drake.viz

    model, mde = files
    monkeypatch.setattr(focus_drake.viz, "start_meshcat", _stop)  # after the models are loaded
    with pytest.raises(Stop):
        main(["plan", "--scenario", "source_rope", "--model", str(model), "--mde", str(mde),
              "--record", str(model.parent / "r.html")])
    assert dict(reads) == {str(model.resolve()): 1, str(mde.resolve()): 1}


def test_online_reads_the_pretrained_checkpoint_once(files, reads, monkeypatch, tmp_path):
    """online: the check, the run's own check, its thresholds: one read of --pretrained.
    (It stops at OnlineRun.run: that the first iteration's episodes and fine-tune in this
    process reuse the read too is not tested here; its worker processes read their own.)"""
    from focus_drake.runs.online.loop import OnlineRun

    model, _ = files
    monkeypatch.setattr(OnlineRun, "run", _stop)  # after config.json is written
    with pytest.raises(Stop):
        main(["online", "--scenario", "source_rope", "--pretrained", str(model), "--run",
              str(tmp_path / "run"), "--iterations", "1", "--no-progress"])
    assert (tmp_path / "run" / "config.json").is_file()
    assert dict(reads) == {str(model.resolve()): 1}


def test_reads_are_kept_only_within_a_command_and_for_the_same_file(files, reads, tmp_path):
    import shutil

    from focus_drake.checks.inputs import load_checkpoint_arg

    model, _ = files
    original = load_dynamics(shutil.copy(model, tmp_path / "copy.pt"))  # what the file holds
    key = str(model.resolve())
    load_dynamics(model)
    load_dynamics(model)
    assert reads[key] == 2  # outside a command: nothing kept
    with checkpoint_reads.reading_each_once():
        first = load_checkpoint_arg("--model", model)
        # A copy per load: changing the first model (its metadata, its weights in place, as a
        # fine-tune does) leaves what the next load gets alone.
        first.checkpoint_metadata["touched"] = True
        with torch.no_grad():
            for tensor in first.state_dict().values():
                tensor.add_(1)
        again = load_dynamics(model)
        assert reads[key] == 3
        assert again.checkpoint_metadata == {"note": "x"}
        assert all(torch.equal(a, b) for a, b in zip(again.state_dict().values(),
                                                     original.state_dict().values()))
        # Rewritten (a new file at the path): read again.
        save_dynamics(DynamicsModel(ROPE, DynamicsConfig(hidden=(8,))), model)
        load_dynamics(model)
        assert reads[key] == 4
    load_dynamics(model)
    assert reads[key] == 5  # the context ended: nothing kept


def test_a_kept_payload_is_copied_down_to_the_weights_dict(files):
    """A caller may change the payload it gets (its fields, its weights' dict) without
    changing the kept one."""
    model, _ = files
    ident = checkpoint_reads.identity(model)
    with checkpoint_reads.reading_each_once():
        got = checkpoint_reads.keep(ident, torch.load(model, weights_only=True))
        first_key = next(iter(got["state_dict"]))
        got["state_dict"].pop(first_key)
        got["metadata"]["note"] = "changed"
        again = checkpoint_reads.kept(ident)
    assert first_key in again["state_dict"] and again["metadata"] == {"note": "x"}


def test_a_file_replaced_while_it_is_read_is_not_kept_as_the_new_file(files, monkeypatch):
    """The file's identity is taken before it is read: a file replaced during the read is
    read again next time (its new contents), not served the old payload under its new
    identity (review 8, #6)."""
    from focus_drake.checks.inputs import load_checkpoint_arg

    model, _ = files
    replacement = DynamicsModel(ROPE, DynamicsConfig(hidden=(8,)))
    with torch.no_grad():
        for tensor in replacement.parameters():
            tensor.fill_(0.5)
    real, replaced = torch.load, []

    def read_then_replace(f, *args, **kwargs):
        payload = real(f, *args, **kwargs)
        if not replaced and Path(f).resolve() == model.resolve():
            replaced.append(save_dynamics(replacement, model))  # atomic: a new inode
        return payload

    monkeypatch.setattr(torch, "load", read_then_replace)
    with checkpoint_reads.reading_each_once():
        checked = load_checkpoint_arg("--model", model)
        used = load_dynamics(model)
    assert replaced
    net = [k for k in replacement.state_dict() if k.startswith("net.")]
    assert all(torch.equal(used.state_dict()[k], replacement.state_dict()[k]) for k in net)
    assert not torch.equal(checked.state_dict()[net[0]], replacement.state_dict()[net[0]])


def test_two_threads_keep_their_own_reads(files):
    """Two commands in two threads (each in its own reading_each_once) neither see nor drop
    each other's kept payloads (review 8, #7: one module-level stack did both)."""
    import threading

    model, _ = files
    ident = checkpoint_reads.identity(model)
    a_in, b_in, a_kept, b_looked = (threading.Event() for _ in range(4))
    seen = {}

    def command_a():
        with checkpoint_reads.reading_each_once():
            a_in.set()
            b_in.wait(10)
            checkpoint_reads.keep(ident, {"who": "a"})
            a_kept.set()
            b_looked.wait(10)
            seen["a"] = checkpoint_reads.kept(ident)

    def command_b():
        a_in.wait(10)
        with checkpoint_reads.reading_each_once():
            b_in.set()
            a_kept.wait(10)
            seen["b"] = checkpoint_reads.kept(ident)
        b_looked.set()

    threads = [threading.Thread(target=command_a), threading.Thread(target=command_b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(20)
    assert seen == {"a": {"who": "a"}, "b": None}
    assert checkpoint_reads.kept(ident) is None  # nor does this thread see either


def test_the_docs_promise_one_read_in_the_command_s_own_process_only():
    """Processes a command starts (online's episode workers, its background fine-tune) read
    the checkpoint themselves: the docs say "in the command's own process", not "once per
    command" (review 8, #4)."""
    import focus_drake.cli

    root = Path(__file__).resolve().parents[2]
    texts = {"docs/reliability.md": (root / "docs" / "reliability.md").read_text(),
             "focus_drake.cli": focus_drake.cli.__doc__,
             "checkpoint_reads": checkpoint_reads.__doc__}
    for where, text in texts.items():
        flat = " ".join(text.split())
        assert "once per command" not in flat, where
        assert "own process" in flat, where
