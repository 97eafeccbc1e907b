"""A dynamics checkpoint stores its domain's parameters and refuses a domain with other ones."""

from __future__ import annotations

import io

import pytest
import torch

from focus_drake.domains.base import get_domain
from focus_drake.water.domain import water_domain
from focus_drake.learning.checkpoint import (
    CheckpointError,
    domain_parameters,
    load_dynamics,
    save_dynamics,
)
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel

SMALL = DynamicsConfig(hidden=(8,))
HEAVY_TARGET = (1.0, 1.0, 1.0, 0.5, 2.0)  # x, y, angle, control, target volume


def _strip_parameters(path):
    """The checkpoint as an older version wrote it: no domain_parameters."""
    payload = torch.load(path, weights_only=True)
    del payload["domain_parameters"]
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    path.write_bytes(buffer.getvalue())


def test_parameters_are_stored_and_restored(tmp_path):
    domain = water_domain(HEAVY_TARGET)
    path = save_dynamics(DynamicsModel(domain, SMALL), tmp_path / "m.pt")
    stored = torch.load(path, weights_only=True)["domain_parameters"]
    assert stored == domain_parameters(domain)
    assert stored["distance_weights"] == list(HEAVY_TARGET)
    assert "gamma" not in stored and "state_names" not in stored
    # Loaded by name (or with no domain), the model gets the distance it was trained with.
    for asked in (None, "water"):
        model = load_dynamics(path, asked)
        assert model.domain.distance_weights == HEAVY_TARGET
        assert model.domain == domain
    # Loaded into the same parameters: accepted, and that very domain object is used.
    same = water_domain(list(HEAVY_TARGET))
    assert load_dynamics(path, same).domain is same


def test_other_parameters_are_refused_naming_the_field(tmp_path):
    path = save_dynamics(DynamicsModel(water_domain(HEAVY_TARGET), SMALL), tmp_path / "m.pt")
    with pytest.raises(CheckpointError, match=r"m\.pt: field 'domain_parameters\.distance_weights' "
                                              r"is \[1\.0, 1\.0, 1\.0, 0\.5, 2\.0\] but the water domain"):
        load_dynamics(path, water_domain())
    rope = get_domain("rope")
    rope_path = save_dynamics(DynamicsModel(rope, SMALL), tmp_path / "rope.pt")
    from dataclasses import replace

    with pytest.raises(CheckpointError, match="domain_parameters.goal_tolerance"):
        load_dynamics(rope_path, replace(rope, goal_tolerance=0.1))
    # gamma and d_max are thresholds, not parameters: a domain with other ones still loads.
    assert load_dynamics(rope_path, replace(rope, gamma=0.2, d_max=0.1)).domain.gamma == 0.2


def test_old_checkpoint_loads_and_warns_once_where_it_cannot_be_checked(tmp_path, capsys):
    path = save_dynamics(DynamicsModel(water_domain(), SMALL), tmp_path / "old.pt")
    _strip_parameters(path)
    assert load_dynamics(path, "water").domain == water_domain()
    assert load_dynamics(path, water_domain()).domain == water_domain()
    assert "warning" not in capsys.readouterr().err  # the defaults: what the old code assumed
    other = water_domain(HEAVY_TARGET)
    assert load_dynamics(path, other).domain is other
    load_dynamics(path, other)
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warnings) == 1
    assert "old.pt" in warnings[0] and "stores no domain parameters" in warnings[0]


def test_shipped_models_still_load():
    for name, domain in (("source_rope", "rope"), ("source_watering", "water")):
        model = load_dynamics(name, domain)
        assert model.domain == get_domain(domain)


def test_mde_checkpoints_store_the_domain_parameters_too(tmp_path):
    from focus_drake.learning.mde.estimator import ModelDeviationEstimator

    heavy = water_domain(HEAVY_TARGET)
    path = ModelDeviationEstimator(heavy).save(tmp_path / "mde.pt")
    assert torch.load(path, weights_only=True)["domain_parameters"]["distance_weights"] == list(HEAVY_TARGET)
    assert ModelDeviationEstimator.load(path, "water").domain == heavy  # by name: the stored ones
    assert ModelDeviationEstimator.load(path, water_domain(HEAVY_TARGET)).domain == heavy
    with pytest.raises(ValueError, match=r"mde\.pt: field 'domain_parameters\.distance_weights' is "
                                         r"\[1\.0, 1\.0, 1\.0, 0\.5, 2\.0\] but the water domain"):
        ModelDeviationEstimator.load(path, water_domain())
    # An MDE written before the field existed loads as before.
    payload = torch.load(path, weights_only=True)
    del payload["domain_parameters"]
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    path.write_bytes(buffer.getvalue())
    assert ModelDeviationEstimator.load(path, water_domain()).domain == water_domain()
