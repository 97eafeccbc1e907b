"""Each checkpoint a user names is read from disk once per command
(focus_drake.learning.checkpoint_reads): the command-line check loads it in full, and the
command's own loads reuse what the check read. Counted by wrapping ``torch.load``."""

from __future__ import annotations

import collections
from pathlib import Path

import pytest
import torch

from focus_drake.cli import main
from focus_drake.domains import get_domain
from focus_drake.learning import checkpoint_reads
from focus_drake.learning.checkpoint import load_dynamics, save_dynamics
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.mde import MDEConfig, ModelDeviationEstimator

ROPE = get_domain("rope")


class Stop(Exception):
    """Raised where the test has seen enough of a command (before any real work)."""


@pytest.fixture()
def files(tmp_path):
    model = save_dynamics(DynamicsModel(ROPE, DynamicsConfig(hidden=(8,))), tmp_path / "model.pt")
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
    """online: the check, the run's own check, its thresholds: one read of --pretrained."""
    from focus_drake.runs.online import OnlineRun

    model, _ = files
    monkeypatch.setattr(OnlineRun, "run", _stop)  # after config.json is written
    with pytest.raises(Stop):
        main(["online", "--scenario", "source_rope", "--pretrained", str(model), "--run",
              str(tmp_path / "run"), "--iterations", "1", "--no-progress"])
    assert (tmp_path / "run" / "config.json").is_file()
    assert dict(reads) == {str(model.resolve()): 1}


def test_reads_are_kept_only_within_a_command_and_for_the_same_file(files, reads):
    from focus_drake.input_checks import load_checkpoint_arg

    model, _ = files
    key = str(model.resolve())
    load_dynamics(model)
    load_dynamics(model)
    assert reads[key] == 2  # outside a command: nothing kept
    with checkpoint_reads.reading_each_once():
        checked = load_checkpoint_arg("--model", model)
        again = load_dynamics(model)
        assert reads[key] == 3
        # A copy per load: changing one model's metadata leaves the next load alone.
        again.checkpoint_metadata["touched"] = True
        assert "touched" not in load_dynamics(model).checkpoint_metadata
        assert all(torch.equal(a, b) for a, b in zip(checked.state_dict().values(),
                                                     again.state_dict().values()))
        # Rewritten (a new file at the path): read again.
        save_dynamics(DynamicsModel(ROPE, DynamicsConfig(hidden=(8,))), model)
        load_dynamics(model)
        assert reads[key] == 4
    load_dynamics(model)
    assert reads[key] == 5  # the context ended: nothing kept
