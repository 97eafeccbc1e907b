"""An MDE records the fingerprint of the dynamics model it was trained with, and pairing it with
another model is refused in one line naming both (focus_drake.learning.pairing, issue 29 item 2)."""

from __future__ import annotations

import pytest
import torch

from focus_drake.domains.base import get_domain
from focus_drake.errors import MissingInputError
from focus_drake.learning.checkpoint import load_dynamics, save_dynamics
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.mde.config import MDEConfig
from focus_drake.learning.mde.estimator import ModelDeviationEstimator
from focus_drake.learning.pairing import (MDEPairingError, check_pairing, dynamics_fingerprint,
                                          short)

ROPE = get_domain("rope")


def _model(seed: int) -> DynamicsModel:
    torch.manual_seed(seed)
    return DynamicsModel(ROPE, DynamicsConfig(hidden=(8,)))


def _mde() -> ModelDeviationEstimator:
    return ModelDeviationEstimator(ROPE, MDEConfig(use_voxels=False, mlp_hidden=(8,), head_hidden=8))


def test_the_fingerprint_is_the_weights_and_config_not_the_file(tmp_path):
    model = _model(0)
    fingerprint = dynamics_fingerprint(model)
    assert fingerprint.startswith("sha256:") and len(fingerprint) == len("sha256:") + 64
    # the same weights through a file and back (another process would read the same bytes)
    loaded = load_dynamics(save_dynamics(model, tmp_path / "a.pt", metadata={"note": "x"}))
    assert dynamics_fingerprint(loaded) == fingerprint
    assert dynamics_fingerprint(_model(1)) != fingerprint  # other weights
    with torch.no_grad():  # one weight nudged (a fine-tune step)
        next(model.parameters()).view(-1)[0] += 1e-6
    assert dynamics_fingerprint(model) != fingerprint


def test_a_saved_mde_records_its_model_and_refuses_another_in_one_line(tmp_path):
    mine = load_dynamics(save_dynamics(_model(0), tmp_path / "mine.pt"))
    other = load_dynamics(save_dynamics(_model(1), tmp_path / "other.pt"))
    path = _mde().save(tmp_path / "mde.pt", dynamics=mine)
    payload = torch.load(path, weights_only=True)
    assert payload["dynamics"] == {"fingerprint": dynamics_fingerprint(mine),
                                   "name": "mine.pt"}  # the file name: no folder in the content
    mde = ModelDeviationEstimator.load(path, ROPE)
    assert mde.dynamics_fingerprint == dynamics_fingerprint(mine)
    assert check_pairing(mde, mine) is True
    with pytest.raises(MDEPairingError) as err:
        check_pairing(mde, other)
    line = str(err.value)
    assert "\n" not in line
    assert line == (f"MDE {path}: trained with dynamics mine.pt (fingerprint "
                    f"{short(dynamics_fingerprint(mine))}), not with {tmp_path / 'other.pt'} "
                    f"(fingerprint {short(dynamics_fingerprint(other))}): its predicted errors "
                    f"are another model's; pair it with its own model, or pass "
                    f"allow_mde_mismatch=True for an experiment")


def test_the_override_accepts_a_mismatch_with_a_warning(tmp_path, capsys):
    mde = _mde()
    mde.record_dynamics(_model(0))
    assert check_pairing(mde, _model(1), allow_mismatch=True) is False
    err = capsys.readouterr().err
    assert "accepted: allow_mde_mismatch=True" in err and err.count("\n") == 1


def test_an_mde_without_a_fingerprint_is_accepted_with_one_warning(tmp_path, capsys):
    """Checkpoints written before the field (the benchmark pairs, old run folders) are accepted:
    one warning line per file saying how to record the model; a run folder's own pair silently."""
    path = _mde().save(tmp_path / "old.pt")
    payload = torch.load(path, weights_only=True)
    del payload["dynamics"]  # as written before the field existed
    torch.save(payload, path)
    mde = ModelDeviationEstimator.load(path, ROPE)
    assert mde.dynamics_fingerprint is None
    assert check_pairing(mde, _model(0)) is False
    assert check_pairing(mde, _model(1)) is False  # the same file: warned once
    err = capsys.readouterr().err
    assert err.count("records no fingerprint") == 1 and "record_dynamics(model)" in err
    assert check_pairing(ModelDeviationEstimator.load(path, ROPE), _model(0),
                         unrecorded="accept") is False
    assert capsys.readouterr().err == ""


def test_a_predict_function_or_no_mde_is_not_checked():
    mde = _mde()
    mde.record_dynamics(_model(0))
    assert check_pairing(mde, _model(1).predict) is False  # a bare function has no fingerprint
    assert check_pairing(None, _model(1)) is False


def test_a_malformed_dynamics_field_names_the_field(tmp_path):
    from focus_drake.learning.checkpoint import CheckpointError

    path = _mde().save(tmp_path / "m.pt", dynamics=_model(0))
    payload = torch.load(path, weights_only=True)
    payload["dynamics"]["fingerprint"] = 3
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match="field 'dynamics': field 'fingerprint' is an int"):
        ModelDeviationEstimator.load(path, ROPE)


def test_load_takes_a_shipped_name_and_names_the_shipped_ones_when_missing(tmp_path):
    with pytest.raises(MissingInputError) as err:
        ModelDeviationEstimator.load("no_such_mde")
    assert "no shipped model of that name" in str(err.value) and "bay_rope_mde" in str(err.value)
    missing = tmp_path / "runs" / "none.pt"  # a path, not a name (and not under the cwd)
    with pytest.raises(MissingInputError) as err:
        ModelDeviationEstimator.load(missing)
    assert str(err.value) == f"MDE checkpoint not found: {missing}"


def test_the_shipped_mde_loads_by_name_and_is_paired_with_the_shipped_model():
    mde = ModelDeviationEstimator.load("bay_rope_mde", ROPE)
    source = load_dynamics("source_rope", ROPE)
    assert mde.label() == "bay_rope_mde" and mde.dynamics_name == "source_rope"
    assert check_pairing(mde, source) is True
    assert mde.uses_previous_error and mde.config.output == "softplus"  # the v3 study's design
    assert (mde.crop_spec.size, mde.crop_spec.resolution) == (32, 0.025)
    assert mde.scene is not None  # the engine bay's voxels
    with pytest.raises(MDEPairingError, match="^MDE bay_rope_mde: trained with dynamics source_rope"):
        check_pairing(mde, _model(0))
