"""The cores run without Drake: tests/core passes with pydrake made unimportable.

Each test starts a fresh interpreter through ``tests/core/pydrake_blocker.py``, which puts a
``sys.meta_path`` finder in front of every other one that raises ImportError for ``pydrake`` and
``pydrake.*`` before anything is imported, and at exit fails (code 3) if a pydrake module was
loaded anyway. The first test shows that the blocker really blocks; the second runs a tiny but
real pipeline of the cores (train, fine-tune with FOCUS, an MDE, checkpoints, a plan); the third
runs every other test of tests/core in that interpreter. When the third is selected, the session
deselects those tests (tests/conftest.py) so that they run once, there, and the third checks
that every one it took over passed.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
BLOCKER = HERE / "pydrake_blocker.py"
REPO = HERE.parents[1]
BLOCKED_RUN = "tests/core/test_no_pydrake.py::test_every_core_test_passes_without_pydrake"  # tests/conftest.py's


def run_blocked(*args, timeout=600) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, str(BLOCKER), *args], capture_output=True, text=True,
                          cwd=REPO, env=env, timeout=timeout)


PROOF = r'''
import importlib, sys
for name in ("pydrake", "pydrake.systems.framework", "pydrake.all"):
    try:
        importlib.import_module(name)
    except ImportError as exc:
        assert "pydrake is blocked" in str(exc), exc
    else:
        raise AssertionError(f"{name} imported despite the blocker")
# A module of the Drake layer cannot load: the blocker is what the cores are tested against.
for name in ("focus_drake.rope.station", "focus_drake.rope.env", "focus_drake.systems.mde_system"):
    try:
        importlib.import_module(name)
    except ImportError as exc:
        assert "pydrake is blocked" in str(exc), (name, exc)
    else:
        raise AssertionError(f"{name} imported without pydrake")
import __main__  # the blocker script itself
print("blocked", len(__main__.PydrakeBlocker.attempts))
'''


def test_the_blocker_really_blocks_pydrake():
    # Without the blocker pydrake is installed and imports (so the blocked runs below mean it).
    plain = subprocess.run([sys.executable, "-c", "import pydrake.systems.framework; print('ok')"],
                           capture_output=True, text=True, cwd=REPO)
    assert plain.returncode == 0 and "ok" in plain.stdout, plain.stderr
    out = run_blocked("-c", PROOF)
    assert out.returncode == 0, out.stdout + out.stderr
    assert int(re.search(r"blocked (\d+)", out.stdout).group(1)) >= 6


PIPELINE = r'''
import sys
import numpy as np
import torch
torch.set_num_threads(1)
from focus_drake.domains.base import get_domain
from focus_drake.data import Transitions
from focus_drake.learning.checkpoint import load_dynamics, save_dynamics
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.mde.config import MDEConfig
from focus_drake.learning.mde.dataset import MDEDataset
from focus_drake.learning.mde.estimator import ModelDeviationEstimator
from focus_drake.learning.trainer import fine_tune, finetune_config, pretrain, pretrain_config
from focus_drake.rope.analytic import AnalyticRopeDynamics, rope_start_state
from focus_drake.rope.planning import make_rope_feasibility
from focus_drake.planning.rrt import PlannerConfig, plan
from focus_drake.planning.sampling import make_displacement_sampler
import focus_drake.planning.problem, focus_drake.domains.registry  # noqa: E401 - pure layers
import focus_drake.rope.domain, focus_drake.water.domain, focus_drake.water.planning  # noqa: E401

out_dir = sys.argv[-1] if len(sys.argv) > 1 else "."
rope = get_domain("rope", num_points=15)
source = AnalyticRopeDynamics(num_points=15)
rng = np.random.default_rng(0)
start = rope_start_state(source)
sampler = make_displacement_sampler(rope, max_displacement=0.08)

def random_transitions(n):
    states = np.repeat(start[None], n, axis=0)
    actions, _ = sampler(start, n, rng)
    return Transitions(states, actions, source.predict(states, actions), np.zeros(n, bool),
                       np.arange(n), np.zeros(n, int), {})

data = random_transitions(600)
model = DynamicsModel(rope, DynamicsConfig(hidden=(32, 32)))
history = pretrain(model, data, rope, pretrain_config(epochs=4, batch_size=64))
errors = [e["train_mean_error"] for e in history.epochs]  # the first record is before training
assert errors[-1] < errors[0], errors
model, tuned = fine_tune(model, random_transitions(200), "focus", rope,
                         finetune_config(epochs=2, gamma=0.05))
path = save_dynamics(model, out_dir + "/tiny.pt")
model = load_dynamics(path, rope)
# The voxel branch too: its crop layout follows the 15-point state (CropSpec.for_state_dim).
mde = ModelDeviationEstimator(rope, MDEConfig(use_voxels=True, mlp_hidden=(16,), voxel_features=16,
                                              patch_levels=((4, 4), (2, 4))))
assert mde.crop_spec.num_points == 15 and mde.crop_spec.left_gripper == 45
mde.train(MDEDataset.from_transitions(random_transitions(96), rope, model.predict), epochs=1)
feasible = make_rope_feasibility([-0.8, -0.8, 0.3], [0.8, 0.8, 1.4], 0.78)
goal = start[:45].reshape(15, 3)[7] + np.array([0.05, 0.05, 0.0])
p = plan(start, goal, model, mde, feasible, sampler, rope,
         PlannerConfig(num_candidates=32, max_extensions=64, smoothing_tries=2, d_max=1.0), 0)
assert p.states.shape[1] == 51 and p.num_actions >= 0 and np.isfinite(p.goal_distance)
print("pipeline ok", len(history.epochs) - 1, len(tuned.epochs) - 1, p.stats.tree_size)
'''


def test_tiny_train_finetune_mde_and_plan_without_pydrake(tmp_path):
    out = run_blocked("-c", PIPELINE.replace('sys.argv[-1] if len(sys.argv) > 1 else "."',
                                             repr(str(tmp_path))))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "pipeline ok 4 2" in out.stdout, out.stdout


@pytest.mark.slow  # 60 s on the idle 2-core machine; `make test` runs it, `make test-fast` does not
def test_every_core_test_passes_without_pydrake(request):
    others = sorted(str(p.relative_to(REPO)) for p in HERE.glob("test_*.py") if p != Path(__file__))
    assert others, "tests/core holds no other tests"
    # -n 0: in the blocked interpreter itself (xdist's workers would be fresh interpreters
    # without the blocker). -rfEsp: a short line per test, PASSED ones included.
    # --color=no: PY_COLORS / FORCE_COLOR in the environment would colour the PASSED lines.
    out = run_blocked("-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider", "--color=no", "-rfEsp", *others,
                      timeout=1200)
    lines = out.stdout.strip().splitlines()
    passed = {line.removeprefix("PASSED ") for line in lines if line.startswith("PASSED ")}  # ids may hold spaces
    # The failures' tracebacks and FAILED lines, without the PASSED lines that follow them.
    tail = "\n".join(line for line in lines if not line.startswith("PASSED "))[-4000:] + out.stderr[-2000:]
    assert out.returncode == 0, tail
    summary = lines[-1]
    assert re.search(r"\d+ passed", summary) and not re.search(r"failed|error|skipped", summary), tail
    assert len(passed) == int(re.search(r"(\d+) passed", summary).group(1)), tail
    # The core tests this session deselected (tests/conftest.py) ran here, and every one passed.
    moved = getattr(request.config, "_core_tests_run_blocked", [])
    missing = [nodeid for nodeid in moved if nodeid not in passed]
    assert not missing, f"{len(missing)} deselected core tests did not pass in the blocked run: {missing[:10]}"


def test_the_core_tests_are_run_once_when_the_blocked_run_is_selected():
    def collect(*args):  # this file and one light core file (collecting all of tests/core takes 10x longer)
        out = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-n", "0", "-p", "no:cacheprovider",
                              "tests/core/test_no_pydrake.py", "tests/core/test_random_action.py", *args],
                             capture_output=True, text=True, cwd=REPO, timeout=300)
        assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
        return out.stdout
    # `make test-fast` (-m "not slow"): the blocked run is left out, so the core tests run here.
    fast = collect("-m", "not slow")
    ids = [line for line in fast.splitlines() if line.startswith("tests/core/")]
    core = [i for i in ids if not i.startswith("tests/core/test_no_pydrake.py")]
    assert len(core) >= 3 and "1 deselected" in fast and "tests/core:" not in fast, fast[-1500:]
    # `make test`: the blocked run takes them over, and the session says so (here, that it did not run).
    full = collect()
    assert sorted(i for i in full.splitlines() if i.startswith("tests/core/")) == \
        sorted([i for i in ids if i.startswith("tests/core/test_no_pydrake.py")] + [BLOCKED_RUN]), full[-1500:]
    assert f"({len(core)} deselected)" in full and f"tests/core: {len(core)} tests were left to {BLOCKED_RUN}, which did not run" in full, full[-1500:]
