"""``validate --config FILE``: a field of the wrong type, unknown or out of range in a run's
config.json is ONE line naming the file and the field, before --out is created."""

from __future__ import annotations

import json

import pytest

from focus_drake.cli import main
from focus_drake.runs.validation.config import ValidationConfig

KNOWN = ", ".join(ValidationConfig().to_dict())
CASES = [
    ({"actions_per_trajectory": "many"}, "actions_per_trajectory: expected int, got str 'many'"),
    ({"seedz": [0]}, f"seedz: unknown field (known fields: {KNOWN})"),
    ({"finetune_epochs": 0}, "finetune_epochs: must be >= 1, got 0"),
    ({"lr": "fast"}, "lr: expected float, got str 'fast'"),
    ({"seeds": [0, -1]}, "seeds[1]: must be in [0, 4294967295], got -1"),
    ({"finetune_training": "magic"}, "finetune_training: unknown 'magic'; known: one_step, trajectory"),
    ({"pretrained_model": " "},
     "pretrained_model: empty; give a folder or a model, or null to collect or pre-train"),
    ({"methods": ["focus", "magic"]},
     "methods: unknown magic; known: focus, all_data, low_initial_error"),
]


@pytest.mark.parametrize("change, line", CASES, ids=[next(iter(c)) for c, _ in CASES])
def test_a_bad_field_is_one_line_naming_the_file(tmp_path, capsys, change, line):
    path = tmp_path / "config.json"
    path.write_text(json.dumps({**ValidationConfig().to_dict(), **change}, indent=1))
    out = tmp_path / "again"
    assert main(["validate", "--config", str(path), "--out", str(out)]) == 2
    assert capsys.readouterr().err == f"focus-drake validate: {path}: {line}\n"
    assert not out.exists()


def test_a_run_config_reads_back(tmp_path):
    path = tmp_path / "config.json"
    config = ValidationConfig(actions_per_trajectory=25, hidden=(64, 64), gamma=0.05)
    path.write_text(json.dumps(config.to_dict()))
    assert ValidationConfig.from_file(path) == config
