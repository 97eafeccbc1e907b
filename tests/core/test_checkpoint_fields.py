"""Checkpoint fields are checked one by one (a missing or mistyped field, a state_dict that does
not fit: one line naming the field, never torch's own text), and anything that is not a user
error keeps its traceback (focus_drake.checks.inputs.load_checkpoint_arg)."""

from __future__ import annotations

import io
import re

import pytest
import torch

from focus_drake.domains.base import get_domain
from focus_drake.errors import InputError
from focus_drake.checks.inputs import load_checkpoint_arg
from focus_drake.learning import checkpoint
from focus_drake.learning.checkpoint import CheckpointError, load_dynamics, save_dynamics
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.mde.config import MDEConfig
from focus_drake.learning.mde.estimator import ModelDeviationEstimator

WATER = get_domain("water")


def _rewrite(path, edit):
    payload = torch.load(path, weights_only=True)
    edit(payload)
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    path.write_bytes(buffer.getvalue())
    return path


@pytest.fixture()
def dynamics_path(tmp_path):
    return save_dynamics(DynamicsModel(WATER, DynamicsConfig(hidden=(8,))), tmp_path / "m.pt")


@pytest.fixture()
def mde_path(tmp_path):
    return ModelDeviationEstimator(WATER, MDEConfig(use_voxels=False)).save(tmp_path / "mde.pt")


def _one_line_error(kind, path) -> str:
    with pytest.raises(InputError) as info:
        load_checkpoint_arg("--model", path, kind)
    text = str(info.value)
    assert "\n" not in text and "Error(s)" not in text and "Traceback" not in text, text
    assert text.startswith(f"--model {path}: "), text
    return text


@pytest.mark.parametrize("edit, expected", [
    (lambda p: p.pop("config"), "field 'config' is missing"),
    (lambda p: p.update(config="hidden=8"), "field 'config' is a str, expected a dict"),
    (lambda p: p["config"].update(width=3), "field 'config' has unknown keys ['width']"),
    (lambda p: p["config"].update(hidden=8), "field 'config': "),
    (lambda p: p.update(metadata=[1]), "field 'metadata' is a list, expected a dict or None"),
    (lambda p: p.update(domain_parameters="x"), "field 'domain_parameters' is a str"),
    (lambda p: p.update(state_dict=[1]), "field 'state_dict' is a list, expected a dict"),
])
def test_a_dynamics_checkpoint_with_odd_fields_is_one_line_naming_the_field(dynamics_path, edit,
                                                                           expected):
    _rewrite(dynamics_path, edit)
    assert expected in _one_line_error("dynamics", dynamics_path)


@pytest.mark.parametrize("edit, expected", [
    (lambda p: p.update(config=[1]), "field 'config' is a list, expected a dict"),
    (lambda p: p.update(state_dim="9"), "field 'state_dim' is a str, expected an int"),
    (lambda p: p.update(scene={"origin": 0}), "field 'scene': field 'origin' is an int"),
    (lambda p: p.update(crop_spec=3), "field 'crop_spec' is an int, expected a dict or None"),
])
def test_an_mde_checkpoint_with_odd_fields_is_one_line_naming_the_field(mde_path, edit, expected):
    _rewrite(mde_path, edit)
    assert expected in _one_line_error("mde", mde_path)


def _rename_first(payload):
    first = next(iter(payload["state_dict"]))
    payload["state_dict"] = {(k + "_renamed" if k == first else k): v
                             for k, v in payload["state_dict"].items()}


def _resize_first_weight(payload):
    key = next(k for k, v in payload["state_dict"].items()
               if v.ndim == 2 and not k.endswith("_renamed"))
    payload["state_dict"][key] = torch.zeros(3, 2)


def test_a_state_dict_that_does_not_fit_is_summarised_in_one_line(dynamics_path, mde_path):
    first = next(iter(torch.load(dynamics_path, weights_only=True)["state_dict"]))
    text = _one_line_error("dynamics", _rewrite(dynamics_path, _rename_first))
    assert (f"field 'state_dict' does not fit the model: 1 missing key (first '{first}'), "
            f"1 unexpected key (first '{first}_renamed')") in text
    with pytest.raises(CheckpointError, match=r"1 mis-sized key \(first '.*': \(3, 2\) in the "
                                              r"file, the model needs \(\d+, \d+\)\)$"):
        load_dynamics(_rewrite(dynamics_path, lambda p: (_rename_first(p), _resize_first_weight(p))))
    text = _one_line_error("mde", _rewrite(mde_path, _rename_first))
    assert "field 'state_dict' does not fit the model: 1 missing key" in text
    assert "1 unexpected key" in text
    with pytest.raises(ValueError, match=r"^MDE checkpoint .*mde\.pt: field 'state_dict' does not "
                                         r"fit the model: 1 missing key .*, 1 unexpected key .*, "
                                         r"1 mis-sized key .*\(3, 2\) in the file"):
        ModelDeviationEstimator.load(_rewrite(mde_path, _resize_first_weight))


def test_an_internal_error_while_loading_keeps_its_traceback(dynamics_path, mde_path,
                                                             monkeypatch):
    """Not a user error: load_checkpoint_arg lets it through (no 'not a usable checkpoint')."""
    def broken(*args, **kwargs):
        raise TypeError("a bug in the model's constructor")

    with monkeypatch.context() as patch:
        patch.setattr(checkpoint, "DynamicsModel", broken)
        with pytest.raises(TypeError, match="a bug in the model's constructor"):
            load_checkpoint_arg("--model", dynamics_path, "dynamics")
    with monkeypatch.context() as patch:
        patch.setattr(ModelDeviationEstimator, "__init__", broken)
        with pytest.raises(TypeError, match="a bug in the model's constructor"):
            load_checkpoint_arg("--mde", mde_path, "mde")
    # Unpatched, both load.
    assert load_checkpoint_arg("--model", dynamics_path, "dynamics").domain.name == "water"
    assert load_checkpoint_arg("--mde", mde_path, "mde").domain.name == "water"


@pytest.mark.parametrize("kind", ["dynamics", "mde"])
def test_a_value_error_of_the_code_is_not_a_user_error(dynamics_path, mde_path, monkeypatch, kind):
    """Only the loaders' CheckpointError (a bad file) becomes the one line; a ValueError the
    code raises while loading a good file is a bug: it propagates as itself, traceback kept."""
    def broken(*args, **kwargs):
        raise ValueError("a bug while building the model")

    if kind == "dynamics":
        monkeypatch.setattr(checkpoint, "DynamicsModel", broken)
    else:
        monkeypatch.setattr(ModelDeviationEstimator, "__init__", broken)
    path = dynamics_path if kind == "dynamics" else mde_path
    with pytest.raises(ValueError, match="a bug while building the model") as info:
        load_checkpoint_arg("--model", path, kind)
    assert not isinstance(info.value, (InputError, CheckpointError))
    assert info.traceback[-1].name == "broken"  # raised where the bug is, not re-raised


@pytest.mark.parametrize("edit, expected", [
    (lambda p: p.update(version=99), "field 'version' is 99, this code reads version"),
    (lambda p: p.update(domain="moon"), "field 'domain': unknown domain 'moon'"),
    (lambda p: p.update(state_dim=3), "state_dim 3, domain 'water' has"),
    (lambda p: p["config"].update(width=3), "field 'config': MDEConfig: unknown fields ['width']"),
])
def test_a_bad_mde_file_is_a_checkpoint_error(mde_path, edit, expected):
    """The MDE loader raises CheckpointError (not a bare ValueError) for every bad file, which
    the command line turns into one line naming the flag."""
    _rewrite(mde_path, edit)
    with pytest.raises(CheckpointError, match=re.escape(expected)):
        ModelDeviationEstimator.load(mde_path)
    assert expected in _one_line_error("mde", mde_path)


def test_a_dynamics_checkpoint_of_an_unknown_domain_is_a_checkpoint_error(dynamics_path):
    _rewrite(dynamics_path, lambda p: p.update(domain="moon"))
    with pytest.raises(CheckpointError, match=r"m\.pt: field 'domain': unknown domain 'moon'"):
        load_dynamics(dynamics_path)


@pytest.mark.parametrize("key", ["domain", "state_dim", "action_dim", "config", "state_dict"])
def test_an_mde_checkpoint_missing_a_field_says_so_once(mde_path, key):
    """One message for a missing field (checkpoint.check_fields), the same as for dynamics
    (crop_spec and scene may be absent: None, no voxels)."""
    _rewrite(mde_path, lambda p: p.pop(key))
    with pytest.raises(CheckpointError) as info:
        ModelDeviationEstimator.load(mde_path)
    assert str(info.value) == f"MDE checkpoint {mde_path}: field '{key}' is missing"


ROPE = get_domain("rope")


@pytest.fixture()
def rope_mde_path(tmp_path):
    small = MDEConfig(mlp_hidden=(8,), voxel_features=8, head_hidden=8)
    return ModelDeviationEstimator(ROPE, small).save(tmp_path / "rope_mde.pt")


@pytest.mark.parametrize("edit, expected", [
    (lambda p: p["config"].update(frame="gripper"),
     "field 'config': frame 'gripper' / architecture 'mlp' are for the rope domain, not 'water'"),
    (lambda p: p["config"].update(architecture="conv1d"), "field 'config': frame 'centroid' / "
                                                          "architecture 'conv1d' are for the rope"),
])
def test_a_dynamics_config_the_domain_cannot_build_is_one_line_naming_the_field(dynamics_path,
                                                                                edit, expected):
    """A water checkpoint whose config asks for the rope-only gripper frame (or conv1d): the
    loader checks the config against the domain before building the model (review 8, #1)."""
    _rewrite(dynamics_path, edit)
    with pytest.raises(CheckpointError, match=re.escape(expected)):
        load_dynamics(dynamics_path)
    assert expected in _one_line_error("dynamics", dynamics_path)


@pytest.mark.parametrize("edit, expected", [
    (lambda p: p["crop_spec"].update(num_points=200),
     "field 'crop_spec': CropSpec needs state entries up to 600, domain 'rope' has 81"),
    (lambda p: p["crop_spec"].update(size=15),
     "field 'crop_spec': crop size 15 is not divisible by the patch factors (2, 4)"),
    (lambda p: p["config"].update(head_hidden=-1), "field 'config': MDEConfig.head_hidden must be >= 1"),
    (lambda p: p["config"].update(mlp_hidden=[0]), "field 'config': MDEConfig.mlp_hidden must be positive"),
    (lambda p: p["scene"].update(occupancy=torch.zeros(3, dtype=torch.bool)),
     "field 'scene' needs an origin of 3 numbers, a 3-D occupancy"),
    (lambda p: p.update(normalised="yes"), "field 'normalised' is a str, expected a bool or None"),
])
def test_an_mde_crop_spec_or_config_that_does_not_fit_is_one_line_naming_the_field(
        rope_mde_path, edit, expected):
    """A rope MDE whose crop spec reaches past the rope's states (and the like): checked before
    the estimator is built, a CheckpointError naming the field (review 8, #1)."""
    def with_scene(payload):
        payload["scene"] = {"origin": torch.zeros(3, dtype=torch.float64), "resolution": 0.05,
                            "occupancy": torch.zeros(2, 2, 2, dtype=torch.bool), "key": "k"}
        edit(payload)

    _rewrite(rope_mde_path, with_scene)
    with pytest.raises(CheckpointError, match=re.escape(expected)):
        ModelDeviationEstimator.load(rope_mde_path)
    assert expected in _one_line_error("mde", rope_mde_path)


def test_an_mde_asking_voxels_of_a_domain_without_them_names_the_config(mde_path):
    _rewrite(mde_path, lambda p: p["config"].update(use_voxels=True))
    expected = "field 'config': the voxel crops need states of rope points then two grippers"
    with pytest.raises(CheckpointError, match=re.escape(expected)):
        ModelDeviationEstimator.load(mde_path)


def test_the_constructors_still_refuse_what_the_loaders_check():
    """The checks moved into functions the loaders call first; building a model directly
    raises the same ValueError as before (not a CheckpointError: no file is involved)."""
    from focus_drake.voxels.crops import CropSpec

    with pytest.raises(ValueError, match="are for the rope domain, not 'water'") as info:
        DynamicsModel(WATER, DynamicsConfig(frame="gripper"))
    assert not isinstance(info.value, CheckpointError)
    with pytest.raises(ValueError, match="absolute_inputs is implemented for the mlp"):
        DynamicsConfig(frame="gripper", absolute_inputs=True, architecture="conv1d")
    with pytest.raises(ValueError, match="CropSpec needs state entries up to 600"):
        ModelDeviationEstimator(ROPE, MDEConfig(), CropSpec(num_points=200, left_gripper=75, right_gripper=78))
    with pytest.raises(ValueError, match="not divisible by the patch factors"):
        ModelDeviationEstimator(ROPE, MDEConfig(), ROPE.crop_spec(size=15))
