"""Warming the numba kernels before spawning workers (focus_drake.numba_compile.warm_kernels):
the table of kernel modules is complete, and the warm-up compiles exactly the signatures the
code calls the kernels with, so that workers load them from numba's cache instead of compiling
their own (read-only inputs included: they would need a version of their own)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

import focus_drake
from focus_drake.numba_compile import KERNEL_MODULES, kernel_array

PACKAGE_ROOT = Path(focus_drake.__file__).resolve().parent


def test_every_kernel_module_is_in_the_warm_up_table():
    found = set()
    for path in PACKAGE_ROOT.rglob("*.py"):
        if "compiled(__name__" in path.read_text():
            parts = path.relative_to(PACKAGE_ROOT.parent).with_suffix("").parts
            found.add(".".join(parts))
    assert found == set(KERNEL_MODULES)
    for caller in KERNEL_MODULES.values():
        source = (PACKAGE_ROOT.parent / (caller.replace(".", "/") + ".py")).read_text()
        assert "\ndef warm_compiled() -> None:" in source, caller


def test_kernel_array_copies_only_what_a_kernel_cannot_take():
    a = np.arange(12.0).reshape(3, 4)
    assert kernel_array(a) is a
    ro = np.broadcast_to(np.arange(4.0), (1, 4))  # C-ordered but read-only
    out = kernel_array(ro)
    assert out is not ro and out.flags.writeable and np.array_equal(out, ro)
    strided = kernel_array(a[:, ::2])
    assert strided.flags.c_contiguous and np.array_equal(strided, a[:, ::2])
    assert kernel_array(np.zeros(3, bool), dtype=None).dtype == bool


def test_the_warm_up_compiles_the_signatures_the_code_calls():
    """A fresh process: after warm_kernels, the calls a run makes (an MDE with a scene, the
    water features, IK with one and with many targets and the default or a read-only seed,
    the obstacle test on read-only points) add no signature to any kernel."""
    script = textwrap.dedent("""
        import numpy as np
        import numba
        from focus_drake.numba_compile import warm_kernels
        from focus_drake import voxel_kernels
        from focus_drake.learning import mde_kernels
        from focus_drake.rope import ik_kernel

        def signatures():
            out = {}
            for module in (voxel_kernels, mde_kernels, ik_kernel):
                for name, obj in vars(module).items():
                    if isinstance(obj, numba.core.registry.CPUDispatcher):
                        out[f"{module.__name__}.{name}"] = set(obj.signatures)
            return out

        warm_kernels()
        warmed = signatures()
        for name in ("first_layer_preactivation", "state_features"):
            assert len(warmed[f"focus_drake.learning.mde_kernels.{name}"]) == 1, warmed
        assert len(warmed["focus_drake.rope.ik_kernel.solve_ik"]) == 1, warmed
        assert len(warmed["focus_drake.voxel_kernels._any_occupied_near"]) == 1, warmed

        from focus_drake.domains.base import get_domain
        from focus_drake.learning.mde.estimator import ModelDeviationEstimator
        from focus_drake.learning.mde.features import compiled_features
        from focus_drake.voxels.grid import VoxelGrid
        rng = np.random.default_rng(0)
        occupancy = np.zeros((40, 40, 40), bool)
        occupancy[10:20, 10:20, :5] = True
        scene = VoxelGrid(np.array([-0.5, -0.5, 0.0]), 0.025, occupancy, "box")
        mde = ModelDeviationEstimator("rope", scene=scene)
        s = rng.normal(0.0, 0.2, (6, 81))
        s.setflags(write=False)
        mde.predict_error(np.repeat(s, 2, axis=0), np.zeros((12, 6)), np.repeat(s, 2, axis=0))
        mde.predict_error(s, np.zeros((6, 6)), s)
        water = get_domain("water")
        w = rng.normal(size=(3, water.state_dim))
        compiled_features(water, w, np.zeros((3, water.action_dim)), w)
        from focus_drake.rope.kinematics import RobotKinematics
        kin = RobotKinematics()
        left, right = (kin.nominal_poses[f][:3, 3] for f in ("left_tool", "right_tool"))
        for b in (1, 5):
            kin.reachable(np.tile(left, (b, 1)), np.tile(right, (b, 1)))
        seed = np.broadcast_to(kin.q_nominal, (3, 16))
        kin.reachable(np.tile(left, (3, 1)), np.tile(right, (3, 1)), q_seed=seed)
        points = rng.uniform(-0.5, 0.5, (20, 3))
        points.setflags(write=False)
        voxel_kernels.any_occupied_near(scene, points, np.zeros((1, 3)))
        after = signatures()
        assert after == warmed, {k: after[k] - warmed[k] for k in after if after[k] != warmed[k]}
        print("ok")
    """)
    root = str(PACKAGE_ROOT.parent)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]),
               OMP_NUM_THREADS="1")
    result = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip().endswith("ok"), result.stdout


def test_kernels_cached_checks_the_warm_up_stamp(tmp_path):
    """An empty cache directory: not cached. One float32 call of the obstacle kernel caches a
    signature a run never uses: still not cached (numba's index has an entry, but not the
    float64 one a worker needs). After warming that module it is (its stamp), the others
    still are not. A stale stamp (the kernel's source changed: another modification time) or
    a deleted index is not cached. A fresh process with its own NUMBA_CACHE_DIR (a few
    seconds: the small obstacle kernel compiles twice)."""
    script = textwrap.dedent("""
        import json
        import numpy as np
        from focus_drake import numba_compile, voxel_kernels
        from focus_drake.numba_compile import kernels_cached, warm_kernels
        voxels = ["focus_drake.voxel_kernels"]
        assert not kernels_cached(voxels) and not kernels_cached()
        f32 = np.zeros((1, 3), np.float32)
        voxel_kernels._any_occupied_near(f32, f32, np.zeros(3, np.float32), np.float32(0.1),
                                         np.zeros((2, 2, 2), bool))
        assert len(voxel_kernels._any_occupied_near.signatures) == 1
        assert not kernels_cached(voxels)
        warm_kernels(voxels)
        assert kernels_cached(voxels) and not kernels_cached()
        stamp = numba_compile._stamp_path(voxels[0])
        good = stamp.read_text()
        record = json.loads(good)
        record["kernels"][0] -= 1.0
        stamp.write_text(json.dumps(record))
        assert not kernels_cached(voxels)
        stamp.write_text(good)
        assert kernels_cached(voxels)
        index = voxel_kernels._any_occupied_near._cache._cache_file._index_path
        import os
        os.unlink(index)
        assert not kernels_cached(voxels)
        print("ok")
    """)
    root = str(PACKAGE_ROOT.parent)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]),
               NUMBA_CACHE_DIR=str(tmp_path / "numba"), OMP_NUM_THREADS="1")
    result = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip().endswith("ok"), result.stdout
    assert any((tmp_path / "numba").rglob("*.focus-drake-warm.json"))  # next to numba's cache


def test_kernels_without_a_disk_cache_count_as_cached(monkeypatch):
    """A kernel module compiled without numba's disk cache (no writable cache location): the
    parent's warm-up could not help the workers, so kernels_cached says True and warm_kernels
    writes no stamp."""
    import types

    import numba

    from focus_drake import numba_compile

    module = types.ModuleType("focus_drake_test_nocache_kernels")
    exec("def kernel(x):\n    return x + 1.0\n"
         "def warm_compiled():\n    kernel(1.0)\n", module.__dict__)
    module.kernel = numba.njit(module.kernel)  # no cache=True: numba's NullCache
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setitem(numba_compile.KERNEL_MODULES, module.__name__, module.__name__)
    assert numba_compile.kernels_cached([module.__name__])
    assert numba_compile._stamp_path(module.__name__) is None
    numba_compile.warm_kernels([module.__name__])
    assert module.kernel.signatures  # warmed (in memory), and nothing written
