"""Which scenario a dataset folder records (focus_drake.data.dataset_scenario):
the manifest's scenario_name, then the trajectories' fingerprint, then an older manifest's
``scenario`` field (what was typed at collection, maybe a YAML path) resolved to its name."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from focus_drake.data import dataset_scenario, save_trajectory
from focus_drake.errors import InputError
from focus_drake.checks.integrity import scenario_fingerprint
from focus_drake.paths import resolve_scenario_path
from focus_drake.domains.registry import load_any_scenario
from focus_drake.commands.arguments import check_data_scenario


def _folder(tmp_path, manifest: dict, fingerprint=None, name="data"):
    folder = tmp_path / name
    folder.mkdir()
    (folder / "manifest.json").write_text(json.dumps(manifest))
    save_trajectory(folder, 0, np.zeros((2, 3)), np.zeros((1, 2)), np.zeros(1, bool), fingerprint)
    return folder


def test_an_older_manifest_with_a_yaml_path_is_resolved_to_the_scenario_name(tmp_path):
    yaml = tmp_path / "my_target.yaml"  # a copy of target_rope: its name field is target_rope
    shutil.copy(resolve_scenario_path("target_rope"), yaml)
    target = load_any_scenario("target_rope")
    folder = _folder(tmp_path, {"scenario": str(yaml)})
    assert dataset_scenario(folder) == ("target_rope", f"manifest.json field 'scenario': {yaml}")
    check_data_scenario("--target-train-data", folder, "--target-scenario", target)  # accepted
    # The same older field naming another shipped scenario is refused, naming it.
    other = _folder(tmp_path, {"scenario": "source_rope"}, name="other")
    with pytest.raises(InputError, match=r"--target-train-data .*other: collected in scenario "
                                         r"'source_rope' \(its manifest.json field 'scenario': "
                                         r"source_rope\), but --target-scenario is 'target_rope'"):
        check_data_scenario("--target-train-data", other, "--target-scenario", target)
    # A path that no longer loads records nothing: taken as given, not refused.
    yaml.unlink()
    assert dataset_scenario(folder) == (None, "")
    check_data_scenario("--target-train-data", folder, "--target-scenario", target)


def test_scenario_name_then_the_fingerprint_come_before_the_older_field(tmp_path):
    source = load_any_scenario("source_rope")
    both = _folder(tmp_path, {"scenario": "whatever/typed.yaml", "scenario_name": "target_rope"},
                   scenario_fingerprint(source, 0), name="both")
    assert dataset_scenario(both) == ("target_rope", "manifest.json")
    fingerprinted = _folder(tmp_path, {"scenario": "target_rope"}, scenario_fingerprint(source, 0),
                            name="fp")
    assert dataset_scenario(fingerprinted) == ("source_rope", "traj_000000.npz")
    assert dataset_scenario(_folder(tmp_path, {}, name="none")) == (None, "")
