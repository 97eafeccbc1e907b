"""Calibrated thresholds (gamma, d_max from the held-out source error), shipped models by name,
and the source-model levers (gripper frame, absolute inputs, symmetry augmentation, conv1d).

Data: the toy linear rope of tests/support/toy_data.py (tests only, not the simulated rope)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from focus_drake.domains.base import get_domain
from focus_drake.learning.checkpoint import load_dynamics, save_dynamics
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.symmetry import augment_batch, mirror_action, mirror_state, rotate_yaw
from focus_drake.learning.thresholds import (
    calibrate, checkpoint_thresholds, model_d_max, model_gamma, resolve_thresholds,
)
from focus_drake.learning.trainer import fine_tune, finetune_config, pretrain, pretrain_config
from focus_drake.learning.workflow import pretrain_from_folders
from toy_data import toy_transitions, write_toy

ROPE = get_domain("rope")
WATER = get_domain("water")
TINY = dict(hidden=(32, 32))


pytestmark = pytest.mark.usefixtures("one_torch_thread")


# -- calibration ------------------------------------------------------------------------------
def test_calibrate_is_the_percentile_and_the_domain_ratio():
    e = np.random.default_rng(0).gamma(2.0, 0.02, size=5000)
    t = calibrate(e, ROPE, data=["x"])
    assert t["gamma"] == pytest.approx(np.percentile(e, 97))
    assert t["d_max"] == pytest.approx(0.5 * t["gamma"])
    assert t["d_max_percentile"] == pytest.approx(100 * np.mean(e < t["d_max"]))
    assert 0 < t["d_max_percentile"] < 97
    assert t["heldout_transitions"] == 5000 and t["data"] == ["x"]
    w = calibrate(e, WATER, percentile=90)
    assert w["gamma"] == pytest.approx(np.percentile(e, 90))
    assert w["d_max"] == pytest.approx(0.7 * w["gamma"])
    with pytest.raises(ValueError, match="no held-out"):
        calibrate([], ROPE)
    with pytest.raises(ValueError, match="percentile"):
        calibrate(e, ROPE, percentile=100)


def test_resolution_order_flag_checkpoint_domain():
    class M:
        thresholds = {"gamma": 0.05, "d_max": 0.025, "percentile": 97.0, "d_max_ratio": 0.5,
                      "heldout_transitions": 10}

    r = resolve_thresholds(M(), ROPE, checkpoint="a.pt")
    assert (r["gamma"], r["d_max"]) == (0.05, 0.025)
    assert r["gamma_source"].startswith("checkpoint a.pt: p97 of 10")
    r = resolve_thresholds(M(), ROPE, gamma=0.2, d_max=None)
    assert r["gamma"] == 0.2 and r["gamma_source"] == "flag" and r["d_max"] == 0.025
    old = resolve_thresholds(object(), ROPE)
    assert (old["gamma"], old["d_max"]) == (ROPE.gamma, ROPE.d_max)
    assert "domain default" in old["gamma_source"] and "domain default" in old["d_max_source"]
    assert model_d_max(M(), ROPE) == 0.025 and model_d_max(object(), ROPE) == ROPE.d_max
    assert model_gamma(M(), ROPE) == 0.05 and model_gamma(None, WATER) == WATER.gamma


def test_pretrain_calibrates_stores_and_fine_tuning_keeps_thresholds(tmp_path):
    src = write_toy(tmp_path / "src", 0, 10)
    out = tmp_path / "m.pt"
    model, history = pretrain_from_folders([src], out, pretrain_config(epochs=3), DynamicsConfig(**TINY),
                                           validation_fraction=0.3, progress=False, percentile=90)
    t = model.thresholds
    assert t["percentile"] == 90 and t["heldout_transitions"] == 30 and t["heldout_trajectories"] == 3
    loaded = load_dynamics(out)
    assert checkpoint_thresholds(loaded) == t
    # the held-out errors are the model's: recompute gamma from them
    from focus_drake.learning.trainer import one_step_errors, split_by_trajectory
    from focus_drake.learning.workflow import load_folders

    _, val = split_by_trajectory(load_folders([src]), 0.3, seed=0)
    e, _ = one_step_errors(loaded, val)
    assert t["gamma"] == pytest.approx(np.percentile(e, 90), rel=1e-5)
    # the checkpoint's gamma, resolved by the caller, is what fine-tuning uses; the trainer
    # resolves nothing (gamma None is refused) and the fine-tuned checkpoint keeps the thresholds
    with pytest.raises(ValueError, match="TrainConfig.gamma"):
        fine_tune(loaded, toy_transitions(3, n_traj=3, steps=10), "focus", ROPE,
                  finetune_config(epochs=1), in_place=False)
    gamma = resolve_thresholds(loaded, ROPE)["gamma"]
    assert gamma == t["gamma"]
    tuned, hist = fine_tune(loaded, toy_transitions(3, n_traj=3, steps=10), "focus", ROPE,
                            finetune_config(epochs=1, gamma=gamma), in_place=False)
    assert hist.gamma == pytest.approx(t["gamma"])
    save_dynamics(tuned, tmp_path / "f.pt", {"method": "focus"})
    assert load_dynamics(tmp_path / "f.pt").thresholds["gamma"] == pytest.approx(t["gamma"])


def test_calibration_folder_and_no_heldout(tmp_path):
    src = write_toy(tmp_path / "src", 0, 6)
    cal = write_toy(tmp_path / "cal", 1, 2)
    model, _ = pretrain_from_folders([src], tmp_path / "m.pt", pretrain_config(epochs=1),
                                     DynamicsConfig(**TINY), calibration_data=[cal], progress=False)
    assert model.thresholds["heldout_transitions"] == 20 and model.thresholds["calibration_data"] == [str(cal)]
    with pytest.raises(ValueError, match="held out"):
        pretrain_from_folders([src], tmp_path / "x.pt", pretrain_config(epochs=1), DynamicsConfig(**TINY),
                              calibration_data=[src], progress=False)
    none, _ = pretrain_from_folders([src], tmp_path / "n.pt", pretrain_config(epochs=1),
                                    DynamicsConfig(**TINY), validation_fraction=0.0, progress=False)
    assert none.thresholds is None and load_dynamics(tmp_path / "n.pt").thresholds is None


def test_old_checkpoint_without_thresholds_loads_and_falls_back(tmp_path):
    model = DynamicsModel(ROPE, DynamicsConfig(**TINY))
    save_dynamics(model, tmp_path / "old.pt", {"kind": "pretrain"})
    old = load_dynamics(tmp_path / "old.pt")
    assert old.thresholds is None
    r = resolve_thresholds(old, ROPE)
    assert r["gamma"] == ROPE.gamma and "no calibrated thresholds" in r["gamma_source"]


def test_pretrain_and_adapt_verbs_report_thresholds(tmp_path, capsys):
    from focus_drake.cli import main

    src = write_toy(tmp_path / "src", 0, 6)
    tgt = write_toy(tmp_path / "tgt", 1, 3, follow=0.85, distract_prob=0.4)
    m = tmp_path / "m.pt"
    assert main(["pretrain", "--data", str(src), "--out", str(m), "--epochs", "1", "--hidden", "32,32",
                 "--val-fraction", "0.34", "--percentile", "80", "--no-progress"]) == 0
    out = capsys.readouterr().out
    gamma = load_dynamics(m).thresholds["gamma"]
    assert "calibrated gamma" in out and "(p80)" in out
    assert main(["adapt", "--model", str(m), "--data", str(tgt), "--out", str(tmp_path / "f.pt"),
                 "--epochs", "1", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert f"gamma {gamma:.4g} (checkpoint" in out
    meta = load_dynamics(tmp_path / "f.pt").checkpoint_metadata
    assert meta["gamma"] == pytest.approx(gamma) and meta["gamma_source"].startswith("checkpoint")
    assert main(["adapt", "--model", str(m), "--data", str(tgt), "--out", str(tmp_path / "g.pt"),
                 "--epochs", "1", "--gamma", "0.3", "--no-progress"]) == 0
    assert "gamma 0.3 (flag)" in capsys.readouterr().out


# -- shipped models by name -------------------------------------------------------------------
def test_model_names_resolve_to_the_pretrained_folder(tmp_path, monkeypatch):
    import focus_drake.paths as paths

    folder = tmp_path / "pretrained"
    folder.mkdir()
    monkeypatch.setattr(paths, "pretrained_dir", lambda: folder)
    model = DynamicsModel(ROPE, DynamicsConfig(**TINY))
    save_dynamics(model, folder / "source_rope.pt")
    assert paths.resolve_model_path("source_rope") == folder / "source_rope.pt"
    assert load_dynamics("source_rope").config.hidden == (32, 32)
    with pytest.raises(FileNotFoundError, match=r"no shipped model of that name .*known: dynamics models source_rope\)"):
        paths.resolve_model_path("source_ropes")
    (folder / "bay_rope_mde.pt").write_bytes(b"")  # an MDE is listed apart from the dynamics models
    with pytest.raises(FileNotFoundError, match=r"known: dynamics models source_rope; MDEs bay_rope_mde\)"):
        paths.resolve_model_path("source_ropes")
    with pytest.raises(FileNotFoundError, match="checkpoint not found: runs/x.pt"):
        paths.resolve_model_path("runs/x.pt")
    # an existing file of that name wins over the shipped one
    monkeypatch.chdir(tmp_path)
    save_dynamics(DynamicsModel(ROPE, DynamicsConfig(hidden=(16,))), tmp_path / "source_rope")
    assert load_dynamics("source_rope").config.hidden == (16,)
    assert paths.default_pretrained("water") == "source_watering"


def test_planner_uses_the_d_max_it_is_given():
    """plan() with an MDE needs a float d_max (the caller resolves the checkpoint's calibrated
    one, model_d_max) and re-derives nothing from the dynamics model."""
    from focus_drake.planning.rrt import PlannerConfig, plan

    model = DynamicsModel(ROPE, DynamicsConfig(**TINY))
    model.fit_normalizers(*[np.asarray(x) for x in (toy_transitions(0, n_traj=2).states,
                                                    toy_transitions(0, n_traj=2).actions,
                                                    toy_transitions(0, n_traj=2).next_states)])
    start = toy_transitions(0, n_traj=1).states[0]

    class ConstantMDE:
        def predict_error(self, states, actions, predicted):
            return np.full(len(states), 0.05)

    def sample(state, k, rng):
        return state[list(ROPE.action_reference_indices)] + rng.normal(0, 0.02, (k, 6)), np.ones(k, int)

    cfg = PlannerConfig(max_extensions=20, num_candidates=4, random_accepts=False, smoothing_tries=0)
    goal = start[3 * 12:3 * 12 + 3] + np.array([5.0, 0, 0])  # unreachable
    feasible = None
    with pytest.raises(ValueError, match="PlannerConfig.d_max"):
        plan(start, goal, model, ConstantMDE(), feasible, sample, ROPE, cfg, np.random.default_rng(0))
    model.thresholds = {"gamma": 0.2, "d_max": 0.1}
    wide = plan(start, goal, model, ConstantMDE(), feasible, sample, ROPE,
                replace(cfg, d_max=model_d_max(model, ROPE)), np.random.default_rng(0))
    model.thresholds = {"gamma": 0.02, "d_max": 0.01}
    tight = plan(start, goal, model, ConstantMDE(), feasible, sample, ROPE,
                 replace(cfg, d_max=model_d_max(model, ROPE)), np.random.default_rng(0))
    assert wide.stats.tree_size > 1 and tight.stats.tree_size == 1
    # the thresholds the model carries do not matter once d_max is given
    again = plan(start, goal, model, ConstantMDE(), feasible, sample, ROPE, replace(cfg, d_max=0.1),
                 np.random.default_rng(0))
    assert again.stats.tree_size == wide.stats.tree_size


# -- levers -----------------------------------------------------------------------------------
def _fitted(config, seed=0):
    torch.manual_seed(seed)
    model = DynamicsModel(ROPE, config)
    tr = toy_transitions(seed, n_traj=5)
    model.fit_normalizers(tr.states, tr.actions, tr.next_states)
    with torch.no_grad():  # random but not tiny weights
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    return model, tr


def _transform(states, actions, angle, shift):
    a = torch.full((states.shape[0],), angle, dtype=torch.float64)
    s = rotate_yaw(states, a) + shift.repeat(states.shape[1] // 3)
    u = rotate_yaw(actions, a) + shift.repeat(2)
    return s, u


def test_gripper_frame_is_exactly_equivariant():
    model, tr = _fitted(DynamicsConfig(frame="gripper", **TINY))
    model = model.double()
    s = torch.as_tensor(tr.states[:50])
    a = torch.as_tensor(tr.actions[:50])
    shift = torch.tensor([0.3, -1.2, 0.4], dtype=torch.float64)
    with torch.no_grad():
        pred = model(s, a)
        s2, a2 = _transform(s, a, 1.1, shift)
        pred2 = model(s2, a2)
        expected, _ = _transform(pred, a, 1.1, shift)
    assert torch.allclose(pred2, expected, atol=1e-9)
    # the centroid frame is translation- but not rotation-invariant
    cmodel, _ = _fitted(DynamicsConfig(**TINY))
    cmodel = cmodel.double()
    with torch.no_grad():
        moved = cmodel(s + shift.repeat(27), a + shift.repeat(2)) - shift.repeat(27)
        assert torch.allclose(moved, cmodel(s, a), atol=1e-9)
        rotated = cmodel(*_transform(s, a, 1.1, torch.zeros(3, dtype=torch.float64)))
        assert not torch.allclose(rotated, _transform(cmodel(s, a), a, 1.1, torch.zeros(3, dtype=torch.float64))[0],
                                  atol=1e-4)


def test_absolute_inputs_are_frozen_in_pretraining_and_train_when_fine_tuning():
    model = DynamicsModel(ROPE, DynamicsConfig(frame="gripper", absolute_inputs=True, **TINY))
    pretrain(model, toy_transitions(0, n_traj=6, steps=10), ROPE, pretrain_config(epochs=2))
    assert torch.count_nonzero(model.absolute_layer.weight) == 0
    assert model.absolute_layer.weight.requires_grad
    assert model.flops_per_transition() == 2 * (87 * 32 + 32 * 32 + 32 * 81) + 2 * 5 * 32
    tuned, _ = fine_tune(model, toy_transitions(1, n_traj=3, steps=10, follow=0.8), "all_data", ROPE,
                         finetune_config(epochs=1, gamma=ROPE.gamma), in_place=False)
    assert torch.count_nonzero(tuned.absolute_layer.weight) > 0
    with pytest.raises(ValueError, match="needs frame 'gripper'"):
        DynamicsConfig(absolute_inputs=True)
    with pytest.raises(ValueError, match="rope domain"):
        DynamicsModel(WATER, DynamicsConfig(frame="gripper"))


def test_mirror_and_rotation_are_symmetries_of_the_toy_rope():
    """The toy rope is left/right symmetric, so a mirrored transition is a valid transition."""
    tr = toy_transitions(0, n_traj=2)
    s = torch.as_tensor(tr.states)
    a = torch.as_tensor(tr.actions)
    ns = torch.as_tensor(tr.next_states)
    assert torch.equal(mirror_state(mirror_state(s, 25), 25), s)
    assert torch.equal(mirror_action(mirror_action(a)), a)
    m = mirror_state(s, 25)
    # the mirrored rope's first point is the old last point with x negated; grippers swapped
    assert torch.allclose(m[:, 0:3], s[:, 72:75] * torch.tensor([-1.0, 1, 1], dtype=s.dtype))
    assert torch.allclose(m[:, 75:78], s[:, 78:81] * torch.tensor([-1.0, 1, 1], dtype=s.dtype))
    # the toy dynamics (rope follows the grippers linearly) commute with the mirror
    mn = mirror_state(ns, 25)
    follow = (mn[:, 75:81] - m[:, 75:81])
    assert torch.allclose(follow, mirror_action(a) - m[:, 75:81], atol=1e-9)
    g = torch.Generator().manual_seed(0)
    s0, acts, tgt = augment_batch(ROPE, s[:8], a[:8, None], ns[:8, None], g, yaw=True, mirror=True)
    assert s0.shape == (8, 81) and acts.shape == (8, 1, 6) and tgt.shape == (8, 1, 81)
    # distances are preserved by every transform
    assert torch.allclose(ROPE.distance(s0, tgt[:, 0]), ROPE.distance(s[:8], ns[:8]), atol=1e-9)
    g2 = torch.Generator().manual_seed(0)
    again = augment_batch(ROPE, s[:8], a[:8, None], ns[:8, None], g2, yaw=True, mirror=True)
    assert all(torch.equal(x, y) for x, y in zip((s0, acts, tgt), again))
    with pytest.raises(ValueError, match="rope domain"):
        augment_batch(WATER, torch.zeros(2, 9), torch.zeros(2, 1, 3), torch.zeros(2, 1, 9), g, yaw=True)


def test_augmentation_changes_training_and_rotation_augmented_model_generalises():
    train = toy_transitions(0, n_traj=20)
    plain = DynamicsModel(ROPE, DynamicsConfig(**TINY))
    torch.manual_seed(0)
    pretrain(plain, train, ROPE, pretrain_config(epochs=3, lr=3e-3))
    aug = DynamicsModel(ROPE, DynamicsConfig(**TINY))
    torch.manual_seed(0)
    pretrain(aug, train, ROPE, pretrain_config(epochs=3, lr=3e-3, augment_yaw=True, augment_mirror=True))
    assert not torch.equal(plain.net[0].weight, aug.net[0].weight)
    # on a rotated copy of the data the augmented model is better than the plain one
    test = toy_transitions(5, n_traj=5)
    ang = torch.full((len(test),), 2.0, dtype=torch.float64)
    s = rotate_yaw(torch.as_tensor(test.states), ang).numpy()
    a = rotate_yaw(torch.as_tensor(test.actions), ang).numpy()
    ns = rotate_yaw(torch.as_tensor(test.next_states), ang).numpy()
    assert aug.errors(s, a, ns).mean() < plain.errors(s, a, ns).mean()


def test_conv1d_architecture_trains_and_counts_flops():
    cfg = DynamicsConfig(architecture="conv1d", conv_channels=16, conv_layers=3, frame="gripper")
    model = DynamicsModel(ROPE, cfg)
    train = toy_transitions(0, n_traj=10)
    h = pretrain(model, train, ROPE, pretrain_config(epochs=3, lr=3e-3))
    assert h.epochs[-1]["train_mean_error"] < h.epochs[0]["train_mean_error"]
    assert model.predict(train.states[:7], train.actions[:7]).shape == (7, 81)
    c = 16
    expected = 2 * 25 * 5 * ((3 + 1 + 12) * c + 2 * c * c) + 2 * c * 3 * 25 + 2 * c * 6
    assert model.flops_per_transition() == expected
    with pytest.raises(ValueError, match="unknown architecture"):
        DynamicsConfig(architecture="transformer")


def test_lever_checkpoints_round_trip(tmp_path):
    for cfg in (DynamicsConfig(frame="gripper", absolute_inputs=True, **TINY),
                DynamicsConfig(architecture="conv1d", conv_channels=8, conv_layers=2)):
        model, tr = _fitted(cfg)
        save_dynamics(model, tmp_path / "m.pt")
        back = load_dynamics(tmp_path / "m.pt")
        assert back.config == cfg
        assert np.allclose(back.predict(tr.states[:5], tr.actions[:5]), model.predict(tr.states[:5], tr.actions[:5]))


def test_pretraining_is_bit_for_bit_reproducible(tmp_path):
    """The same command twice (one thread, seeded) gives identical weight tensors."""
    from focus_drake.cli import main

    src = write_toy(tmp_path / "src", 0, 6)
    for name in ("a", "b"):
        assert main(["pretrain", "--data", str(src), "--out", str(tmp_path / f"{name}.pt"), "--epochs", "2",
                     "--hidden", "32,32", "--augment-yaw", "--augment-mirror", "--frame", "gripper",
                     "--no-progress"]) == 0
    a = torch.load(tmp_path / "a.pt", weights_only=True)["state_dict"]
    b = torch.load(tmp_path / "b.pt", weights_only=True)["state_dict"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert main(["pretrain", "--data", str(src), "--out", str(tmp_path / "c.pt"), "--epochs", "2",
                 "--hidden", "32,32", "--augment-yaw", "--augment-mirror", "--frame", "gripper",
                 "--seed", "1", "--no-progress"]) == 0
    c = torch.load(tmp_path / "c.pt", weights_only=True)["state_dict"]
    assert not torch.equal(a["net.0.weight"], c["net.0.weight"])


def test_yaw_rotation_helper_rotates_points():
    x = torch.tensor([[1.0, 0.0, 0.5, 0.0, 2.0, -1.0]], dtype=torch.float64)
    r = rotate_yaw(x, torch.tensor([math.pi / 2], dtype=torch.float64))
    assert torch.allclose(r, torch.tensor([[0.0, 1.0, 0.5, -2.0, 0.0, -1.0]], dtype=torch.float64), atol=1e-12)


def test_command_lines_take_model_names_and_threshold_flags():
    import argparse

    from focus_drake.commands import online as online_cmd
    from focus_drake.commands import plan as plan_cmd
    from focus_drake.commands import validate as validate_cmd
    from focus_drake.runs.online.config import default_pretrained_for

    p = argparse.ArgumentParser()
    validate_cmd.add_arguments(p)
    args = p.parse_args(["--pretrained", "source_rope", "--gamma", "0.05"])
    cfg = validate_cmd.build_config(args)
    assert cfg.pretrained_model == "source_rope" and cfg.gamma == 0.05
    assert validate_cmd.build_config(p.parse_args(["--pretrained", "source_rope"])).gamma is None
    p = argparse.ArgumentParser()
    online_cmd.add_arguments(p)
    args = p.parse_args(["--run", "r", "--gamma", "0.06"])
    cfg = online_cmd.config_from_args(args)
    assert cfg.gamma == 0.06 and cfg.d_max is None and cfg.pretrained == ""
    p = argparse.ArgumentParser()
    plan_cmd.add_arguments(p)
    args = p.parse_args([])
    assert args.model is None and args.d_max is None
    assert default_pretrained_for("target_rope") == "source_rope"
    assert default_pretrained_for("target_rope_soft") == "source_rope"
    assert default_pretrained_for("target_watering") == "source_watering"


def test_validation_with_a_shipped_model_uses_its_calibrated_gamma(tmp_path, monkeypatch):
    import focus_drake.paths as paths
    from focus_drake.runs.validation.config import ValidationConfig
    from focus_drake.runs.validation.run import run_validation

    folder = tmp_path / "pretrained"
    src = write_toy(tmp_path / "src", 0, 8)
    pretrain_from_folders([src], folder / "source_rope.pt", pretrain_config(epochs=2), DynamicsConfig(**TINY),
                          validation_fraction=0.25, progress=False)
    monkeypatch.setattr(paths, "pretrained_dir", lambda: folder)
    gamma = load_dynamics("source_rope").thresholds["gamma"]
    train = write_toy(tmp_path / "tt", 1, 4, follow=0.85, distract_prob=0.4)
    val = write_toy(tmp_path / "tv", 2, 3, follow=0.85, distract_prob=0.4)
    config = ValidationConfig(pretrained_model="source_rope", target_train_data=str(train),
                              target_validation_data=str(val), finetune_epochs=1, seeds=(0, 1),
                              validation_transitions=None, bootstrap_samples=100)
    results = run_validation(config, tmp_path / "run", progress=False, log=lambda *_: None)
    assert results["gamma"] == pytest.approx(gamma) and gamma != ROPE.gamma
    assert results["gamma_source"].startswith("checkpoint source_rope: p97 of 20 held-out")
    assert results["pretrained_thresholds"]["gamma"] == pytest.approx(gamma)
    assert f"gamma {gamma:.4g} (checkpoint source_rope" in (tmp_path / "run" / "report.txt").read_text()
