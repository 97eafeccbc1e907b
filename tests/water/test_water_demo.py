"""``focus-drake demo --scenario target_watering`` runs the watering pipeline in miniature: the
domain's source scene and model size with --pretrain, the domain's online defaults under the
demo's budgets, the watering episode recorder (real physics, training and planning; tiny sizes)."""

import contextlib
import io
import json
import shutil
from pathlib import Path

import pytest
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


@pytest.fixture(scope="module")
def shipped_model_demo(tmp_path_factory):
    """``demo --scenario target_watering`` from the shipped model with the tiny sizes, run once:
    (its --out, exit code, what it printed). The rerun test extends a copy of it; nothing writes
    into it."""
    out = tmp_path_factory.mktemp("water_demo") / "demo"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        rc = main(["demo", "--scenario", "target_watering", "--out", str(out), *TINY])
    return out, rc, printed.getvalue()


def test_demo_runs_the_watering_pipeline_from_the_shipped_model(shipped_model_demo):
    out, rc, printed = shipped_model_demo
    assert rc == 0
    assert "the shipped pre-trained model 'source_watering'" in printed
    # The stages as the user follows them: 1 of 4 ... 4 of 4.
    stages = [line.split("] ", 1)[1].split(":")[0] for line in printed.splitlines() if "] stage " in line]
    assert stages == [f"stage {k} of 4" for k in range(1, 5)]
    assert run_config(out)["pretrained"].endswith("source_watering.pt")
    # the shipped model's path once (its thresholds' source is "its checkpoint"), and in the closing list
    # relative to the working folder when inside it, as the demo's own outputs are
    from focus_drake.commands.demo import shown_path
    from focus_drake.paths import pretrained_dir

    shipped = pretrained_dir() / "source_watering.pt"
    (line,) = [ln for ln in printed.splitlines() if "p97 of" in ln and ln.startswith("  ")]
    assert line.startswith(f"  {shown_path(shipped)} (gamma ") and line.count("source_watering.pt") == 1, line
    assert "= gamma x 0.7 (its checkpoint: p97 of" in line, line
    (listed,) = [ln.split(": ", 1)[1] for ln in printed.splitlines() if ln.startswith("  pre-trained model (shipped): ")]
    assert Path(listed).resolve() == shipped.resolve() and listed == shown_path(shipped)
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


def _recorded(out: Path) -> dict:
    """Every file the demo's online run and evaluation recorded, by path: its bytes."""
    run = out / "online_focus"
    return {str(p.relative_to(run)): p.read_bytes() for sub in ("data", "episodes", "plans", "models",
                                                                "iterations", "evaluation")
            for p in sorted((run / sub).rglob("*")) if p.is_file()}


def test_demo_rerun_extends_or_refuses_other_settings(shipped_model_demo, tmp_path, capsys):
    """A demo run again in its --out: a larger --iterations extends it (keeping every file it
    recorded), other settings are refused in one line before any work (the new-user trial ran
    the rope demo's folder again with --scenario target_watering, --iterations, --episodes)."""
    from file_trees import tree_hash

    out = tmp_path / "demo"
    asked = {"--scenario": "target_watering", **dict(zip(TINY[::2], TINY[1::2]))}

    def demo(**changes):
        flags = {**asked, **{"--" + k.replace("_", "-"): str(v) for k, v in changes.items()}}
        return main(["demo", "--out", str(out), *[x for kv in flags.items() for x in kv]])

    # The first demo() in this --out: the module's demo (the same flags), copied here.
    made, rc, _ = shipped_model_demo
    assert rc == 0
    shutil.copytree(made, out)
    first = _recorded(out)
    assert demo(iterations=2) == 0
    record = json.loads((out / "online_focus" / "config.json").read_text())
    assert record["config"]["iterations"] == 2 and record["extended_from"] == [1]
    after = _recorded(out)
    assert {k: after[k] for k in first} == first  # nothing recorded is lost or rewritten
    assert "models/dynamics_001.pt" in after and "evaluation/eval_001_000.json" in after
    assert json.loads((out / "demo.json").read_text())["settings"]["iterations"] == 2
    asked["--iterations"] = "2"
    for change, words in (({"episodes": 2}, "--episodes 2 (the demo's: 1)"),
                          ({"iterations": 1}, "--iterations 1 (the demo's: 2)"),
                          ({"scenario": "target_rope_soft"}, "--scenario target_rope_soft (the demo's: "
                                                             "target_watering)")):
        before = tree_hash(out)
        capsys.readouterr()
        rc = demo(**change)
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1, err
        assert err[0].startswith(f"focus-drake demo: --out {out}: holds a target_watering demo of other "
                                 "settings: asked for ") and words in err[0], err[0]
        assert "use --out NEW for this demo, or --fresh" in err[0]
        assert tree_hash(out) == before
