"""Every config dataclass loads and dumps with pydrake's yaml_load_typed / yaml_dump_typed."""

import dataclasses

import pytest
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from focus_drake.learning.dynamics import DynamicsConfig
from focus_drake.learning.mde.config import MDEConfig
from focus_drake.learning.trainer import TrainConfig
from focus_drake.runs.online.config import OnlineConfig
from focus_drake.paths import resolve_scenario_path
from focus_drake.planning.rrt import PlannerConfig
from focus_drake.rope.scenario import Scenario, load_scenario
from focus_drake.runs.validation.config import ValidationConfig
from focus_drake.water.scenario import WateringScenario, load_watering_scenario

# Each config with values that differ from its defaults in every kind of field it has.
CASES = [
    PlannerConfig(num_candidates=16, d_max=0.05, random_accepts=False, time_limit_s=2.5),
    DynamicsConfig(hidden=(64, 32, 16), activation="tanh"),
    MDEConfig(use_voxels=False, patch_levels=((2, 8), (2, 16)), mlp_hidden=(32,), grad_clip=0.0),
    TrainConfig(epochs=3, grad_clip_norm=0.0, gamma=0.05, threads=1, phi="1.0"),
    OnlineConfig(method="all_data", pretrained="source_rope", iterations=3, d_max=0.07),
    ValidationConfig(hidden=(128, 128), seeds=(0, 1), collect_seeds=(3, 4, 5),
                     methods=("focus", "all_data"), gamma=0.1),
]


@pytest.mark.parametrize("config", CASES, ids=lambda c: type(c).__name__)
def test_round_trip(config):
    cls = type(config)
    for obj in (cls(), config):
        text = yaml_dump_typed(obj)
        back = yaml_load_typed(schema=cls, data=text)
        assert back == obj, text
        assert yaml_dump_typed(back) == text
        # Sequences come back as the tuples the code compares and hashes.
        for f in dataclasses.fields(cls):
            if isinstance(getattr(obj, f.name), tuple):
                assert isinstance(getattr(back, f.name), tuple), f.name


def test_none_is_written_as_absent_and_read_from_null():
    # Drake's convention: yaml_dump_typed leaves out None values, so a None whose default is
    # not None reads back as the default; "off" is 0 for the clipping norms (see yaml_config).
    assert "grad_clip_norm" not in yaml_dump_typed(TrainConfig(grad_clip_norm=None))
    assert yaml_load_typed(schema=TrainConfig, data="grad_clip_norm: null\n").grad_clip_norm is None
    assert yaml_load_typed(schema=MDEConfig, data="grad_clip: null\n").grad_clip is None


def test_partial_yaml_keeps_the_other_defaults():
    config = yaml_load_typed(schema=PlannerConfig, data="max_extensions: 200\n")
    assert config == PlannerConfig(max_extensions=200)
    dyn = yaml_load_typed(schema=DynamicsConfig, data="hidden: [32, 32]\n")
    assert dyn.hidden == (32, 32) and dyn.activation == "relu"


@pytest.mark.parametrize("name", ["source_rope", "target_rope", "target_rope_soft", "target_rope_bay2"])
def test_rope_scenarios_round_trip(name):
    scenario = load_scenario(name)
    plain = yaml_load_typed(schema=Scenario, filename=str(resolve_scenario_path(name)))
    text = yaml_dump_typed(scenario)
    assert yaml_dump_typed(plain) == text
    assert yaml_dump_typed(yaml_load_typed(schema=Scenario, data=text)) == text


@pytest.mark.parametrize("name", ["source_watering", "target_watering"])
def test_watering_scenarios_round_trip(name):
    scenario = load_watering_scenario(name)
    text = yaml_dump_typed(scenario)
    back = yaml_load_typed(schema=WateringScenario, data=text)
    assert back == scenario
