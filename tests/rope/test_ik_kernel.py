"""The compiled (numba) batched IK against the numpy reference and Pinocchio."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import focus_drake
from focus_drake.rope import robot as R
from focus_drake.rope.kinematics import IkSettings, RobotKinematics, rotation_angle

MAX_Q_DIFFERENCE = 1e-8  # rad: "equal to float round-off" after up to 25 DLS iterations


@pytest.fixture(scope="module")
def backends():
    compiled = RobotKinematics()
    assert compiled.settings.backend == "numba"  # the default
    reference = RobotKinematics(settings=IkSettings(backend="numpy"))
    return compiled, reference


def _nominal_tools(kinematics):
    return np.concatenate([kinematics.nominal_poses[f][:3, 3] for f in R.TOOL_FRAMES])


def _test_set(kinematics, rng, n):
    """Targets near, inside and outside the workspace; seeds nominal, random within the
    limits, with joints exactly on a limit, or outside the limits (clipped by the IK)."""
    nominal = _nominal_tools(kinematics)
    near = nominal + rng.uniform(-0.12, 0.12, (n, 6))
    left = np.column_stack([rng.uniform(0.3, 1.2, n), rng.uniform(-0.2, 0.6, n),
                            rng.uniform(0.3, 1.3, n)])
    right = left + np.column_stack([rng.uniform(-0.2, 0.2, n), -rng.uniform(0.1, 0.6, n),
                                    rng.uniform(-0.2, 0.2, n)])
    workspace = np.concatenate([left, right], axis=1)
    outside = nominal + rng.uniform(-1.5, 1.5, (n, 6))
    targets = np.concatenate([near, workspace, outside])
    m = len(targets)
    lower, upper = kinematics.lower, kinematics.upper
    seeds = np.empty((m, 16))
    kind = rng.integers(0, 4, m)
    seeds[kind == 0] = kinematics.q_nominal
    seeds[kind == 1] = rng.uniform(lower, upper, ((kind == 1).sum(), 16))
    on_limit = rng.uniform(lower, upper, ((kind == 2).sum(), 16))
    mask = rng.random(on_limit.shape) < 0.3
    on_limit[mask] = np.where(rng.random(on_limit.shape) < 0.5, lower, upper)[mask]
    seeds[kind == 2] = on_limit
    span = upper - lower
    seeds[kind == 3] = rng.uniform(lower - 0.2 * span, upper + 0.2 * span,
                                   ((kind == 3).sum(), 16))
    return targets, seeds


def _compare(compiled, reference, targets, seeds, rotations=None):
    q_c, ok_c = compiled.inverse_kinematics(targets[:, :3], targets[:, 3:], seeds, rotations)
    q_r, ok_r = reference.inverse_kinematics(targets[:, :3], targets[:, 3:], seeds, rotations)
    flips = int((ok_c != ok_r).sum())
    difference = np.abs(q_c - q_r).max(axis=1)
    return flips, difference, ok_c, q_c


def test_compiled_ik_equals_the_numpy_reference_on_a_large_random_set(backends):
    compiled, reference = backends
    targets, seeds = _test_set(compiled, np.random.default_rng(10), 2000)  # 6000 items
    flips, difference, ok, _ = _compare(compiled, reference, targets, seeds)
    print(f"compiled vs numpy IK: {len(ok)} items, {ok.sum()} reachable, {flips} flags differ, "
          f"max |dq| {difference.max():.2e} rad")
    # Exact agreement on the flags: no borderline item is allowed to flip on this set.
    assert flips == 0
    assert difference.max() < MAX_Q_DIFFERENCE, difference.max()
    # The set exercises both answers in quantity: from the nominal seed the targets near the
    # nominal tools are all reachable, from random seeds few are, far outside none.
    nominal_seed = (seeds == compiled.q_nominal).all(axis=1)
    assert ok[:2000][nominal_seed[:2000]].mean() > 0.95
    assert 600 < ok.sum() < 5400
    far = np.abs(targets - _nominal_tools(compiled)).max(axis=1) > 1.4
    assert far.sum() > 500 and not ok[far].any()


def test_compiled_ik_equals_the_reference_with_other_settings_and_rotations(backends):
    compiled, reference = backends
    settings = IkSettings(iterations=9, damping=0.05, rotation_weight=0.5, max_step=0.15,
                          position_tolerance=0.003, rotation_tolerance=np.radians(1.0),
                          stall_window=2, stall_ratio=0.9)
    compiled = RobotKinematics(settings=settings)
    reference = RobotKinematics(settings=dataclasses.replace(settings, backend="numpy"))
    rng = np.random.default_rng(11)
    targets, seeds = _test_set(compiled, rng, 500)
    # Held orientations tilted by up to ~30 degrees, and one nearly turned over (angle ~pi).
    tilt = Rotation.from_rotvec(rng.normal(0.0, 0.3, (2, 3))).as_matrix()
    for rotations in (tilt @ compiled.held_rotations,
                      Rotation.from_rotvec([[0, 0, 3.1], [3.1, 0, 0]]).as_matrix()
                      @ compiled.held_rotations):
        flips, difference, ok, _ = _compare(compiled, reference, targets, seeds, rotations)
        assert flips == 0
        assert difference.max() < MAX_Q_DIFFERENCE, difference.max()
    # The other settings do change the answers, so the agreement above tests their wiring.
    default_q, _ = backends[0].inverse_kinematics(targets[:, :3], targets[:, 3:], seeds)
    q, _ = compiled.inverse_kinematics(targets[:, :3], targets[:, 3:], seeds)
    assert np.abs(default_q - q).max() > 1e-3


def test_compiled_ik_handles_tiny_empty_and_non_finite_batches_as_the_reference(backends):
    compiled, reference = backends
    nominal = _nominal_tools(compiled)
    for batch in (nominal[None], np.empty((0, 6))):
        flips, difference, ok, q = _compare(compiled, reference, batch, compiled.q_nominal)
        assert flips == 0 and q.shape == (len(batch), 16)
        assert difference.size == 0 or difference.max() < MAX_Q_DIFFERENCE
    bad = np.array([nominal, nominal])
    bad[0, 1] = np.nan
    q_c, ok_c = compiled.inverse_kinematics(bad[:, :3], bad[:, 3:])
    q_r, ok_r = reference.inverse_kinematics(bad[:, :3], bad[:, 3:])
    assert ok_c.tolist() == ok_r.tolist() == [False, True]
    np.testing.assert_allclose(q_c, q_r, atol=MAX_Q_DIFFERENCE)  # NaN where numpy has NaN


def test_compiled_ik_solutions_check_out_with_pinocchio(backends):
    compiled, _ = backends
    rng = np.random.default_rng(12)
    targets, seeds = _test_set(compiled, rng, 40)
    cfg = compiled.settings
    q, ok = compiled.inverse_kinematics(targets[:, :3], targets[:, 3:], seeds)
    assert 10 < ok.sum() < len(ok) - 10
    assert np.all(q >= compiled.lower) and np.all(q <= compiled.upper)
    for i in range(len(q)):
        poses = compiled.fk(q[i])  # Pinocchio
        position = max(np.linalg.norm(poses[f][:3, 3] - targets[i, 3 * t: 3 * t + 3])
                       for t, f in enumerate(R.TOOL_FRAMES))
        rotation = max(rotation_angle(poses[f][:3, :3], compiled.held_rotations[t])
                       for t, f in enumerate(R.TOOL_FRAMES))
        converged = position < cfg.position_tolerance and rotation < cfg.rotation_tolerance
        # Success is exactly "Pinocchio puts both tools within tolerance at the returned q"
        # (up to round-off at the tolerance itself).
        assert converged == ok[i], (i, position, np.degrees(rotation))


def test_a_bad_backend_name_is_one_clear_error():
    with pytest.raises(ValueError) as error:
        IkSettings(backend="cuda")
    message = str(error.value)
    assert message == "IkSettings.backend: 'cuda' is not one of numba, numpy"


def test_kernel_compiles_without_a_usable_cache_location():
    """With no writable cache location numba refuses ``cache=True``; the kernel then compiles
    in memory with a warning and gives the same answers (a fresh process: the module compiles
    from scratch here, a few seconds)."""
    script = textwrap.dedent("""
        import warnings
        import numpy as np
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            from focus_drake.rope import ik_kernel
        assert any("compiling without a cache" in str(w.message) for w in caught), caught
        from numba.core.caching import NullCache
        assert isinstance(ik_kernel.solve_ik._cache, NullCache)  # in memory, nothing on disk
        from focus_drake.rope.kinematics import IkSettings, RobotKinematics
        compiled = RobotKinematics()
        reference = RobotKinematics(settings=IkSettings(backend="numpy"))
        rng = np.random.default_rng(0)
        nominal = np.concatenate([compiled.nominal_poses[f][:3, 3]
                                  for f in ("left_tool", "right_tool")])
        targets = nominal + rng.uniform(-0.2, 0.2, (50, 6))
        q_c, ok_c = compiled.inverse_kinematics(targets[:, :3], targets[:, 3:])
        q_r, ok_r = reference.inverse_kinematics(targets[:, :3], targets[:, 3:])
        assert (ok_c == ok_r).all() and np.abs(q_c - q_r).max() < 1e-8
        # The other kernel modules import and agree too (one warning per module).
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            from focus_drake import voxel_kernels
            from focus_drake.learning import mde_kernels
        names = [str(w.message).split(":")[0] for w in caught]
        assert names == ["focus_drake.voxel_kernels", "focus_drake.learning.mde_kernels"], names
        from focus_drake.voxels.grid import VoxelGrid
        grid = VoxelGrid(np.zeros(3), 0.1, rng.random((8, 8, 8)) < 0.3, "k")
        points = rng.uniform(-0.1, 0.9, (200, 3))
        hit = voxel_kernels.any_occupied_near(grid, points, np.zeros((1, 3)))
        assert (hit == grid.occupied_at(points)).all() and 0 < hit.mean() < 1
        from focus_drake.domains.base import get_domain
        from focus_drake.learning.mde.features import compiled_features, mde_features
        rope = get_domain("rope")
        s, a, n = (rng.normal(size=(5, rope.state_dim)), rng.normal(size=(5, rope.action_dim)),
                   rng.normal(size=(5, rope.state_dim)))
        assert np.array_equal(compiled_features(rope, s, a, n),
                              mde_features(rope, s, a, n).astype(np.float32))
        print("ok", int(ok_c.sum()))
    """)
    # A locator list in which no locator applies to a plain source file: what numba meets when
    # neither the package's __pycache__ nor a user cache directory is writable.
    root = str(Path(focus_drake.__file__).resolve().parents[1])
    env = dict(os.environ, NUMBA_CACHE_LOCATOR_CLASSES="ZipCacheLocator",
               PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
    result = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("ok "), result.stdout
