"""Pairing an MDE with a dynamics model it was not trained with is refused in one line naming
both: ``plan --mde`` (with ``--allow-mde-mismatch`` to override), the Drake systems (with
``allow_mde_mismatch=True``) and an online run folder (issue 29 item 2)."""

from __future__ import annotations

import pytest
import torch

from focus_drake.cli import main
from focus_drake.domains.base import get_domain
from focus_drake.learning.checkpoint import load_dynamics, save_dynamics
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.mde.config import MDEConfig
from focus_drake.learning.mde.estimator import ModelDeviationEstimator
from focus_drake.learning.pairing import MDEPairingError, dynamics_fingerprint, short

ROPE = get_domain("rope")


class Stop(Exception):
    """Raised where the test has seen enough of a command."""


def _model(seed: int) -> DynamicsModel:
    torch.manual_seed(seed)
    return DynamicsModel(ROPE, DynamicsConfig(hidden=(8,)))


@pytest.fixture()
def pair(tmp_path):
    """(dynamics file, the MDE file trained for it, another dynamics file)."""
    mine = save_dynamics(_model(0), tmp_path / "mine.pt")
    other = save_dynamics(_model(1), tmp_path / "other.pt")
    mde = ModelDeviationEstimator(ROPE, MDEConfig(use_voxels=False, mlp_hidden=(8,), head_hidden=8))
    return mine, mde.save(tmp_path / "mde.pt", dynamics=load_dynamics(mine)), other


def _stop(*args, **kwargs):
    raise Stop


def test_plan_refuses_a_mismatched_pair_in_one_line(pair, capsys):
    mine, mde, other = pair
    code = main(["plan", "--scenario", "source_rope", "--model", str(other), "--mde", str(mde),
                 "--record", str(mde.parent / "r.html")])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err
    assert (f"--mde {mde}: trained with dynamics {mine.name} (fingerprint "
            f"{short(dynamics_fingerprint(load_dynamics(mine)))}), not with --model {other} "
            f"(fingerprint {short(dynamics_fingerprint(load_dynamics(other)))})") in err
    assert err.endswith("pass --allow-mde-mismatch for an experiment")


def test_plan_refuses_the_override_without_an_mde(pair, capsys):
    mine, mde, _ = pair
    code = main(["plan", "--scenario", "source_rope", "--model", str(mine), "--allow-mde-mismatch",
                 "--record", str(mde.parent / "r.html")])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err == ("focus-drake plan: --allow-mde-mismatch needs --mde (it accepts an MDE trained "
                   "for another dynamics model; without an MDE there is no pair to check)")


def test_plan_accepts_its_own_pair_and_a_mismatch_with_the_flag(pair, monkeypatch, capsys):
    import focus_drake.viz

    mine, mde, other = pair
    monkeypatch.setattr(focus_drake.viz, "start_meshcat", _stop)  # past the models' checks
    for model, extra in ((mine, []), (other, ["--allow-mde-mismatch"])):
        with pytest.raises(Stop):
            main(["plan", "--scenario", "source_rope", "--model", str(model), "--mde", str(mde),
                  "--record", str(mde.parent / "r.html"), *extra])
    out = capsys.readouterr()
    assert out.err.count("(accepted: --allow-mde-mismatch)") >= 1
    assert out.out.count(f"MDE: {mde} (--mde)\n") == 2  # the command says which MDE it plans with


def test_the_systems_refuse_a_mismatch_unless_allowed(pair):
    from focus_drake.rope.env import RopeEnvironment
    from focus_drake.rope.scenario import load_scenario
    from focus_drake.systems import ModelDeviationEstimatorSystem, RRTPlannerSystem
    from focus_drake.planning.rrt import PlannerConfig

    mine, mde_file, other = pair
    mde = ModelDeviationEstimator.load(mde_file, ROPE)
    dynamics, wrong = load_dynamics(mine), load_dynamics(other)
    ModelDeviationEstimatorSystem(mde, dynamics)
    with pytest.raises(MDEPairingError, match=r"^MDE .*mde\.pt: trained with dynamics .*mine\.pt"):
        ModelDeviationEstimatorSystem(mde, wrong)
    ModelDeviationEstimatorSystem(mde, wrong, allow_mde_mismatch=True)
    problem = RopeEnvironment(load_scenario("source_rope")).planning_problem()
    config = PlannerConfig(d_max=0.03)
    RRTPlannerSystem.from_problem(ROPE, dynamics, mde, problem, config)
    with pytest.raises(MDEPairingError, match="not with .*other.pt"):
        RRTPlannerSystem.from_problem(ROPE, wrong, mde, problem, config)
    RRTPlannerSystem.from_problem(ROPE, wrong, mde, problem, config, allow_mde_mismatch=True)


def test_a_run_folder_refuses_an_mde_of_another_model(pair):
    from focus_drake.runs.online.config import RunError
    from focus_drake.runs.online.run_folder import paired_models

    mine, mde_file, other = pair
    mde = ModelDeviationEstimator.load(mde_file, ROPE)
    assert paired_models(load_dynamics(mine), mde, mde_file).mde is mde
    with pytest.raises(RunError, match="not with .*other.pt") as refused:
        paired_models(load_dynamics(other), mde, mde_file)
    # no override exists for a run folder's pair: the line names none
    assert str(refused.value).endswith("pair it with its own model")


def test_an_online_fine_tune_records_the_model_it_saved_beside_the_mde(tmp_path):
    """finetune_iteration writes mde_000.pt with the fingerprint of dynamics_000.pt (the model
    fine-tuned in the same call), and the run folder's loaders accept the pair."""
    from dataclasses import asdict

    from focus_drake.data import atomic_write_json, save_trajectory
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.finetune import finetune_iteration
    from focus_drake.runs.online.run_folder import dynamics_path, frozen_models, mde_path
    from toy_data import toy_trajectories  # tests/support

    pretrained = save_dynamics(_model(0), tmp_path / "pre.pt")
    cfg = OnlineConfig(method="focus", scenario="source_rope", pretrained=str(pretrained),
                       episodes_per_iteration=2, dynamics_epochs=1, dynamics_repeat=1,
                       mde_epochs_initial=1, seed=1)
    run = tmp_path / "run"
    atomic_write_json(run / "config.json", {"config": asdict(cfg)})
    (run / "iterations").mkdir()
    for k in range(2):
        tr = toy_trajectories(10 + k, n_traj=1, steps=4, follow=0.8)[0]
        save_trajectory(run / "data", k, tr["states"], tr["actions"], tr["contact"])
    finetune_iteration(run, 0)
    fingerprint = torch.load(mde_path(run, 0), weights_only=True)["dynamics"]["fingerprint"]
    assert fingerprint == dynamics_fingerprint(load_dynamics(dynamics_path(run, 0)))
    assert fingerprint != dynamics_fingerprint(load_dynamics(pretrained))  # the fine-tuned one
    models = frozen_models(run, cfg, 0, ROPE)
    assert models.mde.dynamics_name == dynamics_path(run, 0).name
