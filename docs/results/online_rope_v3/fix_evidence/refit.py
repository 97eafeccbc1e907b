"""Evidence for the study fix (7230c11): with the fixed trainer, the dynamics fine-tunes of the
two runs digested before the fix come out bit for bit as the run folders hold them.
Run from the frozen study checkout: python refit.py RUN_DIR ITERATION..."""
import sys
from pathlib import Path

import torch

from focus_drake.learning.trainer import fine_tune
from focus_drake.learning.thresholds import model_gamma
from focus_drake.runs.online.episode import load_dynamics_checkpoint
from focus_drake.runs.online.finetune import dynamics_train_config
from focus_drake.runs.online.run_folder import _episode_transitions, dynamics_path, read_config

torch.set_num_threads(1)
run = Path(sys.argv[1])
cfg = read_config(run)
for it in map(int, sys.argv[2:]):
    tr = _episode_transitions(run, (it + 1) * cfg.episodes_per_iteration)
    prev = dynamics_path(run, it - 1) if it > 0 else Path(cfg.pretrained)
    model = load_dynamics_checkpoint(prev, None)
    tc = dynamics_train_config(cfg, it, model_gamma(model, model.domain), 0)
    tuned, hist = fine_tune(model, tr, cfg.finetune_method, model.domain, tc)
    stored = load_dynamics_checkpoint(dynamics_path(run, it), None).state_dict()
    new = tuned.state_dict()
    same = set(new) == set(stored) and all(torch.equal(new[k], stored[k]) for k in new)
    print(f"{run.name} iteration {it}: {len(tr)} transitions, {hist.steps} steps, "
          f"dropped {hist.nonfinite_examples_dropped}, skipped {hist.nonfinite_steps_skipped}, "
          f"bit-identical to the stored checkpoint: {same}", flush=True)
