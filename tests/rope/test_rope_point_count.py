"""The number of rope points comes from the scenario: collect -> pretrain -> plan with 15 points.

A 15-point copy of the source scene (everything else as shipped) runs through the command line
as a user would: random-action data, a pre-trained model whose state is 15 x 3 + 6 = 51 wide,
and a planned-and-executed episode with a recorded replay. A 25-point model is refused in that
scene, naming the field that differs.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from focus_drake.cli import main
from focus_drake.rope.domain import goal_points
from focus_drake.learning.checkpoint import CheckpointError, load_dynamics
from focus_drake.paths import scenarios_dir

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def rope15(tmp_path_factory) -> Path:
    text = (scenarios_dir() / "source_rope.yaml").read_text()
    assert "num_points: 25" in text
    path = tmp_path_factory.mktemp("rope15") / "source_rope_15.yaml"
    path.write_text(text.replace("num_points: 25", "num_points: 15")
                    .replace("name: source_rope", "name: source_rope_15"))
    return path


def test_collect_pretrain_plan_with_15_points(rope15, tmp_path, capsys):
    data, model = tmp_path / "data", tmp_path / "model.pt"
    assert main(["collect", "--scenario", str(rope15), "--trajectories", "3", "--actions", "20",
                 "--out", str(data), "--no-progress"]) == 0
    traj = np.load(data / "traj_000000.npz")
    assert traj["states"].shape == (21, 51) and traj["actions"].shape == (20, 6)
    manifest = json.loads((data / "manifest.json").read_text())
    assert manifest["domain_parameters"]["num_points"] == 15
    assert main(["pretrain", "--data", str(data), "--out", str(model), "--epochs", "3",
                 "--hidden", "32,32", "--val-fraction", "0.34", "--no-progress"]) == 0
    dyn = load_dynamics(model)
    assert dyn.domain.state_dim == 51 and dyn.domain.num_points == 15
    assert dyn.domain.goal_indices == tuple(3 * i + c for i in goal_points(15) for c in range(3))
    capsys.readouterr()
    html = tmp_path / "plan.html"
    assert main(["plan", "--scenario", str(rope15), "--model", str(model), "--task", "0",
                 "--attempts", "1", "--plan-time-limit", "2", "--record", str(html)]) == 0
    out = capsys.readouterr().out
    assert "task forward: success" in out
    # the rope's distances are in m (the watering's are fractions: tests/water/test_water_replay.py)
    assert re.search(r"final distance \d+\.\d{3} m, model error \d+\.\d{4} m$", out, re.M), out
    assert html.stat().st_size > 10_000
    # The shipped 25-point model does not fit this scene: refused, naming the field.
    from focus_drake.domains.registry import make_environment

    env = make_environment(rope15)
    assert env.domain.num_points == 15 and env.observe().shape == (51,)
    with pytest.raises(CheckpointError, match="field 'shapes.state_dim' is 81"):
        load_dynamics("source_rope", env.domain)


def test_the_rope_domain_splits_a_state_into_rope_points_and_grippers():
    """Experiments and benchmarks take the point count from the domain (issue 28, item 7)."""
    import numpy as np

    from focus_drake.rope.domain import rope_domain

    d = rope_domain(7)
    s = np.arange(d.state_dim, dtype=float)
    pts = d.rope_points(s)
    assert pts.shape == (7, 3) and pts[1].tolist() == [3.0, 4.0, 5.0]
    left, right = d.gripper_positions(np.stack([s, s]))
    assert left.shape == right.shape == (2, 3)
    assert left[0].tolist() == [21.0, 22.0, 23.0] and right[0].tolist() == [24.0, 25.0, 26.0]
