"""``focus-drake demo --scenario target_watering`` runs the watering pipeline in miniature: the
domain's source scene and model size with --pretrain, the domain's online defaults under the
demo's budgets, the watering episode recorder (real physics, training and planning; tiny sizes)."""

import json
from pathlib import Path

import yaml

from focus_drake.cli import main

CONFIGS = Path(__file__).resolve().parents[2] / "focus_drake" / "water" / "configs"
TINY = ["--iterations", "1", "--episodes", "1", "--eval-episodes", "1", "--seed", "0"]


def run_config(out: Path) -> dict:
    return json.loads((out / "online_focus" / "config.json").read_text())["config"]


def check_online_part(out: Path, printed: str):
    from focus_drake.commands.demo import DEMO_BUDGET

    cfg = run_config(out)
    online = yaml.safe_load((CONFIGS / "online.yaml").read_text())
    assert cfg["scenario"] == "target_watering"
    # the domain's online defaults (phi, extensions), the demo's budgets on top
    assert cfg["phi"] == online["phi"]
    assert cfg["planner_max_extensions"] == online["planner_max_extensions"]
    for field, value in DEMO_BUDGET.items():
        assert cfg[field] == value, field
    assert cfg["episodes_per_iteration"] == 1 and cfg["iterations"] == 1
    html = (out / "episode_replay.html").read_text()
    assert "<html" in html[:1000].lower()
    # the watering recorder (runs.replays), not the rope's
    assert "planned vs executed container" in printed and "planned vs executed rope" not in printed
    assert (out / "evaluation.png").stat().st_size > 0
    assert "last episode: task centre" in printed


def test_demo_runs_the_watering_pipeline_from_the_shipped_model(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--scenario", "target_watering", "--out", str(out), *TINY]) == 0
    printed = capsys.readouterr().out
    assert "the shipped pre-trained model 'source_watering'" in printed
    # The stages as the user follows them: 1 of 4 ... 4 of 4.
    stages = [line.split("] ", 1)[1].split(":")[0] for line in printed.splitlines() if "] stage " in line]
    assert stages == [f"stage {k} of 4" for k in range(1, 5)]
    assert run_config(out)["pretrained"].endswith("source_watering.pt")
    check_online_part(out, printed)


def test_demo_pretrain_collects_the_domains_source_scene(tmp_path, capsys):
    from focus_drake.learning.checkpoint import load_dynamics

    out = tmp_path / "demo"
    assert main(["demo", "--scenario", "target_watering", "--out", str(out), "--pretrain",
                 "--trajectories", "2", "--actions", "4", "--epochs", "2", "--workers", "1", *TINY]) == 0
    printed = capsys.readouterr().out
    stages = [line.split("] ", 1)[1].split(":")[0] for line in printed.splitlines() if "] stage " in line]
    assert stages == [f"stage {k} of 5" for k in range(1, 6)]
    validation = yaml.safe_load((CONFIGS / "validation.yaml").read_text())
    manifest = json.loads((out / "source_data" / "manifest.json").read_text())
    assert manifest["scenario"] == validation["source_scenario"] == "source_watering"
    assert manifest["domain"] == "water" and manifest["transitions"] == 8
    model = load_dynamics(out / "source_model.pt")
    assert model.domain.name == "water"
    assert list(model.config.hidden) == validation["hidden"]  # the domain's model size
    assert run_config(out)["pretrained"] == str(out / "source_model.pt")
    check_online_part(out, printed)
