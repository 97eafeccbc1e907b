"""Trace of the iteration-19 fine-tune of primary/all_data_no_mde_seed200 (issue 26): the
largest per-example squared error of every batch where it exceeds 1 m^2 (and every 50th),
until the trainer stops. Run from a checkout of fd4a872 (before the fix):
python trace.py RUN_DIR > trace.txt"""
import sys
from pathlib import Path

import torch
import focus_drake.learning.trainer as T
from focus_drake.runs.online.finetune import dynamics_train_config
from focus_drake.runs.online.run_folder import read_config, dynamics_path, _episode_transitions, phi_steps_before
from focus_drake.runs.online.episode import load_dynamics_checkpoint
from focus_drake.learning.thresholds import model_gamma
torch.set_num_threads(1)
run = Path(sys.argv[1])
cfg = read_config(run)
it = 19
tr = _episode_transitions(run, (it + 1) * cfg.episodes_per_iteration)
model = load_dynamics_checkpoint(dynamics_path(run, it - 1), None)
gamma = model_gamma(model, model.domain)
tc = dynamics_train_config(cfg, it, gamma, 0)
print(tc, len(tr), flush=True)
orig = T.masked_weighted_loss
state = {"n": 0}
def patched(sq, weights, valid):
    state["n"] += 1
    v = sq.detach()
    per_ex = (v * valid).max(dim=1).values
    if not torch.isfinite(v[valid]).all() or state["n"] % 50 == 0 or per_ex.max() > 1.0:
        bad = (~torch.isfinite(v) & valid).any(dim=1)
        first_bad = [int(torch.nonzero(~torch.isfinite(v[b]) & valid[b])[0]) if bad[b] else -1 for b in range(len(v))]
        print("step", state["n"] - 1, "max per-example sq", float(per_ex.max()), "median", float(per_ex.median()),
              "n nonfinite ex", int(bad.sum()), "first bad steps", [f for f in first_bad if f >= 0],
              "lengths", valid.sum(1).tolist()[:8], flush=True)
        # largest sq by step for the worst example
        w = int(per_ex.argmax())
        row = v[w][valid[w]]
        print("   worst ex sq by step (every 10):", [float(x) for x in row[::10]], flush=True)
    return orig(sq, weights, valid)
T.masked_weighted_loss = patched
try:
    T.fine_tune(model, tr, cfg.finetune_method, model.domain, tc)
except T.TrainingError as e:
    print("ERR", e)
