"""An online run's inference precision: OnlineConfig.inference_precision (default fp32),
applied to the models it plans with and recorded as the CPU allowed it."""

import warnings

import numpy as np
import pytest
import torch

from focus_drake.domains.base import get_domain
from focus_drake.learning import precision
from focus_drake.learning.dynamics import DynamicsModel
from focus_drake.learning.mde.estimator import ModelDeviationEstimator

from mde_problems import ROPE, random_actions, random_ropes

torch.set_num_threads(1)


def fitted_model(seed=0):
    rng = np.random.default_rng(seed)
    states = random_ropes(rng, 64)
    actions = random_actions(rng, states)
    model = DynamicsModel(get_domain("rope"))
    return model.fit_normalizers(states, actions, states + 0.01), states, actions


def test_a_run_records_and_applies_its_precision(monkeypatch):
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.episode import Models
    from focus_drake.runs.online.run_folder import with_inference_precision

    assert OnlineConfig().inference_precision == "fp32"  # the default (a study runs on it)
    model, _, _ = fitted_model()
    mde = ModelDeviationEstimator(ROPE, seed=0)
    cfg = OnlineConfig(pretrained="x", inference_precision="bf16")
    for native, used in ((True, "bf16"), (False, "fp32")):
        monkeypatch.setattr(precision, "native_bf16", lambda native=native: native)
        monkeypatch.setattr(precision, "cpu_bf16_flags",
                            lambda native=native: ("avx512_bf16",) if native else ())
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            models = with_inference_precision(Models(model, mde), cfg)
            record = precision.precision_record(cfg.inference_precision)
        assert (models.dynamics.inference_precision, models.mde.inference_precision) == (used, used)
        assert record == {"requested": "bf16", "used": used, "cpu_native_bf16": native,
                          "cpu_bf16_flags": ["avx512_bf16"] if native else []}
    with pytest.raises(Exception, match="inference_precision: unknown 'int8'"):
        OnlineConfig(pretrained="x", inference_precision="int8").validate()


def test_a_new_run_folder_records_the_precision(tmp_path):
    import json

    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.loop import OnlineRun

    cfg = OnlineConfig(scenario="source_rope", pretrained="source_rope", iterations=1,
                       episodes_per_iteration=1, inference_precision="bf16")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # fp32 where the CPU has no bf16
        OnlineRun(tmp_path / "run", cfg)
    record = json.loads((tmp_path / "run" / "config.json").read_text())
    assert record["config"]["inference_precision"] == "bf16"
    native = precision.native_bf16()
    assert record["inference"] == {"requested": "bf16", "used": "bf16" if native else "fp32",
                                   "cpu_native_bf16": native,
                                   "cpu_bf16_flags": list(precision.cpu_bf16_flags())}
