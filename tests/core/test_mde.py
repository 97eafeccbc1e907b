"""The model deviation estimator: labels, loss, training, checkpoints and its Drake system."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from focus_drake.learning.mde.config import MDEConfig
from focus_drake.learning.mde.dataset import MDEDataset, relabel
from focus_drake.learning.mde.estimator import ModelDeviationEstimator
from focus_drake.learning.mde.training import mde_loss
from focus_drake.voxels.primitives import Primitive, translation
from focus_drake.voxels.grid import voxelize

from mde_problems import (BOX_CENTRE, BOX_HALF, ROPE, box_scene, free_space_dynamics,  # noqa: F401
                          obstacle_problem, random_actions, random_ropes)

torch.set_num_threads(1)


def test_loss_weighting_is_exact_on_hand_numbers():
    d_hat = torch.tensor([0.10, 0.00, 0.30])
    d = torch.tensor([0.05, 0.20, 0.30])
    expected = ((0.05 ** 2) * np.exp(-0.5) + (0.2 ** 2) * np.exp(-2.0) + 0.0) / 3
    assert float(mde_loss(d_hat, d, k=10.0)) == pytest.approx(expected, rel=1e-6)
    assert float(mde_loss(d_hat, d, k=0.0)) == pytest.approx((0.0025 + 0.04) / 3, rel=1e-6)


def test_labels_follow_the_current_dynamics_model():
    rng = np.random.default_rng(0)
    states = random_ropes(rng, 64)
    actions = random_actions(rng, states)
    observed = free_space_dynamics(states, actions)

    class T:  # the Transitions fields relabel needs
        pass

    tr = T()
    tr.states, tr.actions, tr.next_states = states, actions, observed
    exact = MDEDataset.from_transitions(tr, ROPE, free_space_dynamics)
    assert np.allclose(exact.labels, 0.0)
    # A second model that ignores the action: labels become the rope's real motion.
    stale = relabel(exact, lambda s, a: s.copy())
    assert np.allclose(stale.labels, np.linalg.norm(observed[:, :75] - states[:, :75], axis=1))
    assert stale.labels.min() > 0.01
    assert np.array_equal(stale.predicted_next, states)
    # A batched torch model is accepted too, and called in batches.
    calls = []

    def torch_model(s, a):
        calls.append(len(s))
        return torch.from_numpy(free_space_dynamics(s, a) + 0.01)

    shifted = relabel(stale, torch_model, batch_size=20)
    assert calls == [20, 20, 20, 4]
    assert np.allclose(shifted.labels, np.sqrt(75) * 0.01)
    with pytest.raises(ValueError, match="shape"):
        relabel(stale, lambda s, a: s[:, :75])


@pytest.fixture(scope="module")
def scene():
    return box_scene()


def test_training_learns_obstacle_dependent_errors(scene):
    rng = np.random.default_rng(1)
    train, val = obstacle_problem(rng, 2000), obstacle_problem(rng, 300)
    assert np.ptp(train.labels) > 0.05
    # A higher learning rate than the original's 5e-4 keeps this test to a few epochs.
    config = MDEConfig(lr=2e-3)
    with_voxels = ModelDeviationEstimator(ROPE, config, scene=scene, seed=0)
    assert with_voxels.config.use_voxels is True
    without = ModelDeviationEstimator(ROPE, replace(config, use_voxels=False), seed=0)
    with_voxels.fit_normalisation(train)
    before = with_voxels.loss_on(val)
    hist = with_voxels.train(train, epochs=5, validation=val)
    without.train(train, epochs=5)
    assert len(hist["train_loss"]) == len(hist["val_loss"]) == 5
    assert hist["train_loss"][-1] < 0.7 * hist["train_loss"][0]
    after = with_voxels.loss_on(val)
    assert after == pytest.approx(hist["val_loss"][-1])
    assert after < 0.45 * before
    # The errors depend on where the obstacle is, which only the crop shows.
    assert after < 0.5 * without.loss_on(val)
    pred = with_voxels.predict_error(val.states, val.actions, val.predicted_next)
    assert pred.shape == (300,) and pred.min() >= 0.0
    assert np.corrcoef(pred, val.labels)[0, 1] > 0.75
    # Fine-tuning continues from the trained weights (the loss does not jump back up).
    again = with_voxels.train(train, epochs=1)
    assert again["train_loss"][0] < 1.5 * hist["train_loss"][-1]
    # From scratch starts over.
    fresh = with_voxels.train(train.subset(np.arange(64)), epochs=1, from_scratch=True)
    assert with_voxels.loss_on(val) > 1.5 * after and fresh["train_loss"][0] > 0


def test_checkpoint_round_trip_and_mismatch_errors(tmp_path, scene):
    rng = np.random.default_rng(2)
    data = obstacle_problem(rng, 96)
    mde = ModelDeviationEstimator(ROPE, MDEConfig(patch_levels=((4, 16), (2, 16))),
                                  ROPE.crop_spec(size=16, resolution=0.05), scene=scene, seed=3)
    mde.train(data, epochs=1)
    path = mde.save(tmp_path / "mde.pt", extra={"iteration": 4})
    loaded = ModelDeviationEstimator.load(path, domain="rope")
    assert loaded.config == mde.config and loaded.crop_spec == mde.crop_spec
    assert np.array_equal(loaded.scene.occupancy, scene.occupancy)
    a = mde.predict_error(data.states, data.actions, data.predicted_next)
    b = loaded.predict_error(data.states, data.actions, data.predicted_next)
    assert np.allclose(a, b, atol=1e-7) and np.ptp(a) > 0
    with pytest.raises(ValueError, match="crop_spec"):
        ModelDeviationEstimator.load(path, crop_spec=ROPE.crop_spec(size=24, resolution=0.04))
    with pytest.raises(ValueError, match="config"):
        ModelDeviationEstimator.load(path, config=MDEConfig())
    water_like = ROPE.__class__(**{**ROPE.__dict__, "name": "other"})
    with pytest.raises(ValueError, match="domain 'rope', expected 'other'"):
        ModelDeviationEstimator.load(path, domain=water_like)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.pt"):
        ModelDeviationEstimator.load(tmp_path / "junk.pt")
    with pytest.raises(FileNotFoundError):
        ModelDeviationEstimator.load(tmp_path / "missing.pt")


def test_without_voxels_round_trip_and_input_checks(tmp_path):
    rng = np.random.default_rng(4)
    data = obstacle_problem(rng, 64)
    mde = ModelDeviationEstimator(ROPE, MDEConfig(use_voxels=False))
    assert mde.crop_spec is None and mde.net.cnn is None
    mde.train(data, epochs=1)
    loaded = ModelDeviationEstimator.load(mde.save(tmp_path / "flat.pt"))
    assert loaded.crop_spec is None and loaded.scene is None
    assert np.allclose(loaded.predict_error(data.states, data.actions, data.predicted_next),
                       mde.predict_error(data.states, data.actions, data.predicted_next))
    with pytest.raises(ValueError, match="actions must be"):
        mde.predict_error(data.states, data.actions[:, :3], data.predicted_next)
    with pytest.raises(ValueError, match="divisible"):
        ModelDeviationEstimator(ROPE, MDEConfig(), ROPE.crop_spec(size=20))


def test_patch_encoder_equals_strided_conv3d():
    from torch import nn

    from focus_drake.learning.mde.network import PatchEncoder
    from focus_drake.voxels.patches import patch_crops

    torch.manual_seed(0)
    enc = PatchEncoder(16, ((4, 8), (2, 6)), features=5)
    conv1, conv2 = nn.Conv3d(4, 8, 4, stride=4), nn.Conv3d(8, 6, 2, stride=2)
    with torch.no_grad():
        for conv, layer, f in ((conv1, enc.levels[0], 4), (conv2, enc.levels[1], 2)):
            # Patch features are ordered (x, y, z, channel); Conv3d weights (out, in, x, y, z).
            w = layer.weight.reshape(-1, f, f, f, conv.in_channels).permute(0, 4, 1, 2, 3)
            conv.weight.copy_(w)
            conv.bias.copy_(layer.bias)
    rng = np.random.default_rng(0)
    states = random_ropes(rng, 4)
    spec = ROPE.crop_spec(size=16, resolution=0.05)
    scene = voxelize([Primitive.box(2 * BOX_HALF, translation(BOX_CENTRE))], [-1, -1, -0.5],
                     [1, 1, 1.1], 0.025, cache_dir=False)
    x = torch.from_numpy(patch_crops(states, spec, scene, enc.layout))
    with torch.no_grad():
        h = x
        for f, layer in zip(enc.factors, enc.levels):
            h = torch.relu(layer(h.reshape(4, -1, f ** 3 * h.shape[-1])))
        from focus_drake.voxels.patches import local_crops

        ref = torch.relu(conv2(torch.relu(conv1(torch.from_numpy(local_crops(states, spec,
                                                                             scene))))))
    # The encoder's 2x2x2 cells come in (x, y, z) order with channels last.
    assert torch.allclose(h.reshape(4, 2, 2, 2, 6).permute(0, 4, 1, 2, 3), ref, atol=1e-5)
    assert x[..., 0].sum() > 0


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("with_scene", [True, False])
def test_sparse_inference_equals_dense_crops(scene, with_scene, backend):
    # Inference skips crop building (precomputed environment share + sparse rope/grippers);
    # it must compute the same function as the dense crops used in training, with either
    # backend (compiled kernels or the numpy reference).
    rng = np.random.default_rng(6)
    data = obstacle_problem(rng, 200)
    data.states[:20] += np.array([1.5, 0.0, 0.0] * 27)  # crops partly or wholly off the grid
    mde = ModelDeviationEstimator(ROPE, scene=scene if with_scene else None, seed=2)
    mde.inference_backend = backend
    mde.fit_normalisation(data)
    with torch.no_grad():  # non-zero biases so that every term shows
        for layer in mde.net.cnn.levels:
            layer.bias.normal_(0.0, 0.3)
    sparse = mde.predict_error(data.states, data.actions, data.predicted_next)
    mde.sparse_inference = False
    dense = mde.predict_error(data.states, data.actions, data.predicted_next)
    assert np.allclose(sparse, dense, rtol=1e-5, atol=1e-8)
    assert np.ptp(dense) > 1e-4
    # After a training step the precomputed table is rebuilt, not reused.
    mde.sparse_inference = True
    mde.train(data, epochs=1)
    sparse = mde.predict_error(data.states, data.actions, data.predicted_next)
    mde.sparse_inference = False
    assert np.allclose(sparse, mde.predict_error(data.states, data.actions, data.predicted_next),
                       rtol=1e-5, atol=1e-8)


def test_a_domain_without_voxels_trains_and_round_trips(tmp_path):
    # A water-like domain (7-D state, weighted-L1 distance, no scene grid): the MDE runs on
    # the state branch alone.
    from focus_drake.domains.base import Domain, register_domain

    def factory():
        return Domain(name="test_pouring", state_dim=7, action_dim=3,
                      state_names=tuple(f"s{i}" for i in range(7)), gamma=0.1, d_max=0.07,
                      centred_position_slices=(), reference_slice=(0, 3),
                      action_reference_indices=(0, 1, 2), distance_kind="weighted_l1",
                      distance_indices=(0, 1, 5, 6), distance_weights=(1.0, 1.0, 0.5, 0.5))

    register_domain("test_pouring", factory)
    dom = factory()
    rng = np.random.default_rng(8)
    states = rng.uniform(0, 1, (600, 7))
    actions = states[:, :3] + rng.uniform(-0.2, 0.2, (600, 3))
    observed = states.copy()
    observed[:, :3] = actions
    # The model is wrong only when the container (state 2) is tilted past 0.5.
    observed[:, 5] += 0.3 * (states[:, 2] > 0.5)

    def model(s, a):
        out = s.copy()
        out[:, :3] = a
        return out

    data = relabel(MDEDataset(states, actions, observed, states, np.zeros(600), dom), model)
    assert set(np.round(data.labels, 6)) == {0.0, 0.15}
    mde = ModelDeviationEstimator(dom, MDEConfig(lr=2e-3))
    assert mde.config.use_voxels is False and mde.net.cnn is None
    before = mde.train(data, epochs=6)["train_loss"]
    assert before[-1] < 0.3 * before[0]
    loaded = ModelDeviationEstimator.load(mde.save(tmp_path / "pour.pt"), domain="test_pouring")
    pred = loaded.predict_error(states, actions, data.predicted_next)
    assert pred[states[:, 2] > 0.6].mean() > 0.1 > pred[states[:, 2] < 0.4].mean()
    with pytest.raises(ValueError, match="use_voxels"):
        ModelDeviationEstimator(dom, MDEConfig(use_voxels=True))


@pytest.mark.parametrize("sparse", [True, False])
def test_shared_voxel_rows_equal_per_row_inputs(scene, sparse):
    # The planner scores K candidates per extension, which share their start state: the voxel
    # branch is then built once per run of equal consecutive start states. Same numbers as
    # building it for every row, for runs of every length, any order of runs, the dense and
    # the sparse inputs.
    rng = np.random.default_rng(11)
    data = obstacle_problem(rng, 60)
    runs = rng.integers(1, 9, size=40)
    # runs of equal start states, neighbouring runs distinct; one state recurs non-adjacently
    picks = rng.permutation(60)[:40]
    picks[20] = picks[5]
    idx = np.repeat(picks, runs)
    states = data.states[idx]
    actions = data.actions[rng.integers(0, 60, size=idx.size)]
    nxt = data.predicted_next[rng.integers(0, 60, size=idx.size)]
    mde = ModelDeviationEstimator(ROPE, scene=scene, seed=3)
    mde.fit_normalisation(data)
    with torch.no_grad():
        for layer in mde.net.cnn.levels:
            layer.bias.normal_(0.0, 0.3)
    mde.sparse_inference = sparse
    shared = mde.predict_error(states, actions, nxt)
    feats, voxels, index = mde._inputs(states, actions, nxt, sparse)
    assert index is not None and voxels.shape[0] == runs.size  # built once per run
    mde.share_voxel_rows = False
    per_row = mde.predict_error(states, actions, nxt)
    assert np.allclose(shared, per_row, rtol=1e-6, atol=1e-9)
    assert np.ptp(per_row) > 1e-4
    # Chunks of 7 rows split runs across inference chunks: still the same numbers.
    mde.share_voxel_rows, mde.inference_batch_size = True, 7
    assert np.allclose(mde.predict_error(states, actions, nxt), per_row, rtol=1e-6, atol=1e-9)
    mde.inference_batch_size = 1024
    # All rows distinct: no sharing, the plain path.
    mde.share_voxel_rows = True
    assert mde._inputs(data.states, data.actions, data.predicted_next, sparse)[2] is None


def test_inputs_are_checked_once_with_one_line(scene, monkeypatch):
    # One shape check at the public entry (predict_error -> _features; compiled_features on
    # its own), whichever backend computes the features.
    import focus_drake.learning.mde.estimator as mde_module  # predict_error's check

    rng = np.random.default_rng(21)
    data = obstacle_problem(rng, 10)
    mde = ModelDeviationEstimator(ROPE, scene=scene, seed=3)
    mde.fit_normalisation(data)
    calls = []
    checked = mde_module.check_mde_inputs
    monkeypatch.setattr(mde_module, "check_mde_inputs", lambda *a, **k: calls.append(1) or checked(*a, **k))
    for backend in ("numba", "numpy"):
        mde.inference_backend = backend
        calls.clear()
        mde.predict_error(data.states, data.actions, data.predicted_next)
        assert len(calls) == 1, backend
    monkeypatch.undo()
    for args, line in (
            ((data.states, data.actions[:, :5], data.predicted_next), "MDE: actions must be (B, 6), got (10, 5)"),
            ((data.states[0], data.actions, data.predicted_next), "MDE: states must be (B, 81), got (81,)"),
            ((data.states, data.actions[:9], data.predicted_next),
             "MDE: batch sizes differ: states 10, actions 9, predicted_next 10")):
        with pytest.raises(ValueError) as error:
            mde.predict_error(*args)
        assert str(error.value) == line
    from focus_drake.learning.mde.features import compiled_features

    with pytest.raises(ValueError) as error:
        compiled_features(ROPE, data.states, data.actions, data.predicted_next[:, :80])
    assert str(error.value) == "compiled_features: predicted_next must be (B, 81), got (10, 80)"


def test_shared_and_per_row_voxel_inputs_are_the_same_rows(scene):
    # _inputs builds the voxel branch once per run of equal start states: its rows, indexed,
    # are exactly the per-row inputs (the same kernel per row), for both kinds of input.
    rng = np.random.default_rng(22)
    data = obstacle_problem(rng, 12)
    idx = np.repeat(np.arange(12), rng.integers(1, 5, 12))
    s, a, p = data.states[idx], data.actions[idx], data.predicted_next[idx]
    mde = ModelDeviationEstimator(ROPE, scene=scene, seed=3)
    for sparse in (True, False):
        feats, shared, index = mde._inputs(s, a, p, sparse, share=True)
        feats_row, per_row, none = mde._inputs(s, a, p, sparse, share=False)
        assert none is None and index is not None and shared.shape[0] == 12
        assert torch.equal(feats, feats_row) and torch.equal(shared[index], per_row)
    flat = ModelDeviationEstimator(ROPE, MDEConfig(use_voxels=False))
    assert flat._inputs(s, a, p, False)[1:] == (None, None)


def test_the_environment_table_is_reused_for_the_same_scene_and_weights_only(tmp_path, scene):
    # The table depends on the scene and on the first level's environment weights: the same
    # checkpoint loaded twice shares one table; fine-tuned weights get a new one, equal to
    # one computed from scratch.
    from focus_drake.learning.mde import sparse_layer as mde_module
    from focus_drake.voxels.grid import VoxelGrid
    from focus_drake.voxels.crops import environment_grid

    rng = np.random.default_rng(23)
    data = obstacle_problem(rng, 40)
    path = ModelDeviationEstimator(ROPE, scene=scene, seed=4).save(tmp_path / "m.pt")
    first, second = ModelDeviationEstimator.load(path), ModelDeviationEstimator.load(path)
    assert first.scene.occupancy is not second.scene.occupancy  # read twice
    layer = first._sparse_first_layer()
    assert second._sparse_first_layer().table is layer.table
    assert environment_grid(second.scene, second.crop_spec) is layer.env
    second.train(data, epochs=1)  # the weights change: a new table
    rebuilt = second._sparse_first_layer().table
    assert rebuilt is not layer.table and not np.array_equal(rebuilt, layer.table)
    mde_module._TABLES.clear()
    fresh = mde_module.SparseFirstLayer(second.net.cnn, second.crop_spec, second.scene).table
    assert fresh is not rebuilt and np.array_equal(fresh, rebuilt)
    # Another scene under the same key: not the memoised grid.
    other = scene.occupancy.copy()
    other[:5] = True
    changed = VoxelGrid(scene.origin, scene.resolution, other, scene.key)
    assert environment_grid(changed, first.crop_spec) is not layer.env
