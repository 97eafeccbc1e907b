"""AllData's pre-registered trajectory fine-tune (docs/learning.md, "Pre-registered: the offline
re-validation with trajectory training") on each target and fine-tuning seed: where it stops.

    OMP_NUM_THREADS=1 .venv/bin/python docs/results/validation_rope_trajectory/all_data_divergence.py \
        TARGET_ROPE_TRAIN TARGET_ROPE_SOFT_TRAIN

The pre-registered settings (shipped source_rope, its gamma, 20 epochs, batch 32, Adam 1e-3,
clip 0.01, each trajectory one example of 100 steps, repeat 5), method all_data, seeds 0-4,
with the default hand-written backward; for seed 0 also with autograd for one epoch (the two
handle a non-finite step differently: a batch whose every example overflows stops training, a
non-finite gradient skips the step). Before any update, the pre-trained model's open-loop error
along the examples, by step. Prints one line per fine-tune.
"""

import sys
from pathlib import Path

import numpy as np
import torch

from focus_drake.data import load_transitions
from focus_drake.errors import TrainingError
from focus_drake.learning import trainer
from focus_drake.learning.checkpoint import load_dynamics
from focus_drake.learning.rollouts import trajectory_examples, usable_mask
from focus_drake.learning.trainer import fine_tune, finetune_config
from focus_drake.paths import resolve_model_path


def main() -> None:
    torch.set_num_threads(1)
    model = load_dynamics(resolve_model_path("source_rope"), None)
    gamma = float(model.thresholds["gamma"])
    for folder in sys.argv[1:]:
        tr = load_transitions(Path(folder))
        tr = tr.subset(usable_mask(tr))
        index, lengths = trajectory_examples(tr, 100)
        s_all, a_all, ns_all = trainer._tensors(tr)
        e = trainer._Trajectories(index, lengths, s_all, a_all, ns_all, model.domain).errors(model).numpy()
        steps = ", ".join(f"step {t + 1} median {np.median(e[lengths > t, t]):.3f} max {e[lengths > t, t].max():.3f}"
                          for t in (0, 9, 49, 99))
        print(f"{folder}: {len(lengths)} examples; pre-trained open-loop error (m): {steps}")
        runs = [(seed, "manual", 20) for seed in range(5)] + [(0, "autograd", 1)]
        for seed, backward, epochs in runs:
            cfg = finetune_config(epochs=epochs, batch_size=32, lr=1e-3, grad_clip_norm=0.01, gamma=gamma,
                                  seed=seed, examples="trajectories", trajectory_window=100, repeat=5,
                                  trajectory_backward=backward)
            try:
                _, h = fine_tune(model, tr, "all_data", model.domain, cfg, in_place=False)
                last = h.epochs[-1]
                print(f"  seed {seed} {backward} {epochs} epochs: finished, {h.steps} steps made, "
                      f"{h.nonfinite_steps_skipped} skipped, {h.nonfinite_examples_dropped} examples left out; "
                      f"rollout mean error after it {last.get('rollout_mean_error')}")
            except TrainingError as exc:
                print(f"  seed {seed} {backward} {epochs} epochs: {exc}")
            sys.stdout.flush()


if __name__ == "__main__":
    main()
