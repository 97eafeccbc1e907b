"""How far apart two fine-tunes end that differ only at float rounding: the noise floor against
which the hand-written backward (focus_drake.learning.bptt) is compared with autograd.

    OMP_NUM_THREADS=1 .venv/bin/python docs/results/finetune_backward/rounding_floor.py [EPISODES] [REPEAT]

From the shipped source_rope, on the synthetic episodes of benchmarks/finetune_speed.py
(EPISODES episodes of 1-20 actions, default 200: iteration 19 of a 20 x 10 run), FOCUS with the
online fine-tune's budget at that iteration but REPEAT repeats (default 10), three fine-tunes:
autograd; autograd from the same weights times (1 + 1e-7 noise), about one float32 rounding;
and the hand-written backward. Prints the distance (m, the thresholds' unit) between the
models' one-step predictions of the training data, and each model's mean one-step error.
Run from the checkout's root.
"""

import copy
import sys

import numpy as np
import torch

sys.path.insert(0, "benchmarks")
from finetune_speed import synthetic_episodes  # noqa: E402

from focus_drake.data import trajectories_to_transitions  # noqa: E402
from focus_drake.learning.checkpoint import load_dynamics  # noqa: E402
from focus_drake.learning.trainer import fine_tune  # noqa: E402
from focus_drake.paths import resolve_model_path  # noqa: E402
from focus_drake.runs.online.config import OnlineConfig  # noqa: E402
from focus_drake.runs.online.finetune import dynamics_train_config  # noqa: E402


def main() -> None:
    episodes = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    repeat = int(sys.argv[2]) if len(sys.argv) > 2 else 10
    torch.set_num_threads(1)
    model = load_dynamics(resolve_model_path("source_rope"), None)
    data = trajectories_to_transitions(synthetic_episodes(episodes, lengths=(1, 20)))
    tc = dynamics_train_config(OnlineConfig(pretrained="source_rope"), episodes // 10 - 1, gamma=0.05)
    tc.repeat = repeat

    def tuned(start, backward):
        tc.trajectory_backward = backward
        return fine_tune(start, data, "focus", start.domain, tc, in_place=False)[0]

    perturbed = copy.deepcopy(model)
    noise = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in perturbed.parameters():
            p.mul_(1 + 1e-7 * torch.randn(p.shape, generator=noise))
    auto, auto_perturbed, manual = tuned(model, "autograd"), tuned(perturbed, "autograd"), tuned(model, "manual")

    def gap(a, b):
        return model.domain.distance(a.predict(data.states, data.actions), b.predict(data.states, data.actions))

    for name, g in [("autograd vs autograd from weights x (1 + 1e-7 noise)", gap(auto, auto_perturbed)),
                    ("autograd vs manual", gap(auto, manual))]:
        print(name, "max", f"{g.max():.2e}", "median", f"{np.median(g):.2e}")

    def error(m):
        return float(np.mean(model.domain.distance(m.predict(data.states, data.actions), data.next_states)))

    print("mean one-step error: autograd", error(auto), "perturbed", error(auto_perturbed),
          "manual", error(manual), "pre-trained", error(model))


if __name__ == "__main__":
    main()
