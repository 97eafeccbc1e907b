"""The shipped source model's one-step error on a target dataset, free space vs contact.

For every transition of a dataset (``focus-drake collect`` in the target scene, random
actions): the error d(model(s, a), s') in the domain's distance (rope: L2 over the rope points,
m), split by the transition's contact flag (the rope touched anything but its holders during
the motion or the settle). FOCUS relies on free space being where source and target agree:
here the free-space error should be low and the contact error high.

    focus-drake collect --scenario target_rope_bay2 --trajectories 4 --actions 40 --seed 3 --out runs/bay2_random
    .venv/bin/python experiments/scenario_model_error.py --data runs/bay2_random

Prints ``name value`` lines (count, mean, median, p90 and share below gamma for each group).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="dataset folder of the target scene")
    p.add_argument("--model", default="source_rope", help="dynamics checkpoint or shipped name (default source_rope)")
    p.add_argument("--json", default=None, help="also write the figures here")
    args = p.parse_args(argv)

    import torch

    from focus_drake.data import atomic_write_json
    from focus_drake.learning.thresholds import model_gamma
    from focus_drake.learning.workflow import dataset_domain_object, load_folders
    from focus_drake.runs.online.episode import load_dynamics_checkpoint

    torch.set_num_threads(1)
    folder = Path(args.data)
    domain = dataset_domain_object([folder])
    data = load_folders([folder])
    model = load_dynamics_checkpoint(args.model, domain)
    gamma = float(model_gamma(model, domain))
    errors = np.asarray(domain.distance(model.predict(data.states, data.actions), data.next_states), float)
    contact = np.asarray(data.contact, bool)
    out = {"data": str(args.data), "model": args.model, "gamma": gamma, "transitions": int(len(errors)),
           "contact_share": float(contact.mean())}
    print(f"transitions {len(errors)}")
    print(f"contact_share {contact.mean():.3f}")
    print(f"gamma {gamma:.4f}")
    for name, mask in (("free_space", ~contact), ("contact", contact)):
        e = errors[mask]
        row = {"count": int(mask.sum())}
        if len(e):
            row.update(mean=float(e.mean()), median=float(np.median(e)), p90=float(np.quantile(e, 0.9)),
                       below_gamma=float(np.mean(e < gamma)))
        out[name] = row
        for key, value in row.items():
            print(f"{name}_{key} {value:.4f}" if isinstance(value, float) else f"{name}_{key} {value}")
    if args.json:
        atomic_write_json(Path(args.json), out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
