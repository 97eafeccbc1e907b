"""Train an MDE for a dynamics model on random target transitions (for benchmarks/planner_speed.py).

    focus-drake collect --scenario target_rope_soft --trajectories 20 --seed 1 --out runs/tgt_s1
    python experiments/train_benchmark_mde.py --model source_rope --data runs/tgt_s1 --out runs/bench_mde.pt
    python benchmarks/planner_speed.py --mde runs/bench_mde.pt

The MDE is trained from scratch for 10 epochs on labels from ``--model`` (its one-step error on
each transition), with the static scene of ``--scenario``. It has seen only random target data,
so it is much stricter than an MDE adapted online.
"""
import argparse
import time

import numpy as np

from focus_drake.domains.registry import make_environment
from focus_drake.data import load_transitions
from focus_drake.learning.checkpoint import load_dynamics
from focus_drake.learning.mde.config import MDEConfig
from focus_drake.learning.mde.dataset import MDEDataset
from focus_drake.learning.mde.estimator import ModelDeviationEstimator
from focus_drake.learning.thresholds import model_d_max
from focus_drake.paths import resolve_model_path
from focus_drake.threads import use_thread_policy


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="source_rope", help="dynamics checkpoint or shipped name")
    p.add_argument("--data", required=True, help="target dataset folder (focus-drake collect)")
    p.add_argument("--scenario", default="target_rope_soft", help="scene whose voxels the MDE sees")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--out", required=True, help="MDE checkpoint to write")
    args = p.parse_args()
    use_thread_policy(1)
    model = load_dynamics(resolve_model_path(args.model), None)
    transitions = load_transitions(args.data)
    env = make_environment(args.scenario)
    mde = ModelDeviationEstimator(model.domain, MDEConfig(), scene=env.scene_voxels(), seed=0)
    dataset = MDEDataset.from_transitions(transitions, model.domain, model.predict)
    t0 = time.time()
    mde.train(dataset, epochs=args.epochs, seed=0, from_scratch=True)
    d_max = model_d_max(model, model.domain)
    pred = mde.predict_error(dataset.states, dataset.actions, dataset.predicted_next)
    print(f"{len(dataset)} transitions, label mean {dataset.labels.mean():.4f}; below d_max {d_max:.4f}: "
          f"labels {np.mean(dataset.labels < d_max):.2f}, predicted {np.mean(pred < d_max):.2f}; "
          f"{time.time() - t0:.0f} s")
    mde.save(args.out, {"note": f"benchmark MDE for {args.model} on {args.data}"}, dynamics=model)


if __name__ == "__main__":
    main()
