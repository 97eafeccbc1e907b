"""How different are the source and target rope dynamics in free space?

For random source transitions (s, a, s'_source), put a rope with other parameters into the
same state s (same grippers, same rope points, at rest), execute the same action in free space
and measure d(s'_other, s'_source) (the rope domain's distance: L2 over the 3 N rope coordinates).
With the source parameters themselves this gives the noise floor of the state reset.

    .venv/bin/python experiments/dynamics_gap.py [--transitions 25]

Prints one line per parameter set (mean, median, fraction below gamma) and writes
runs/dynamics_gap.json. gamma: the calibrated value of ``--model`` (default the shipped
``source_rope``; p97 of its held-out source error), with the fraction below the original's
0.08 next to it for comparison with older results.

With ``--target-data DIR`` it measures the other direction: for free-space transitions of a
target dataset (contact False, tools tracked within 5 mm), the source rope is put into the
target state and executes the same action; d(source next, target next) says how similar the
dynamics are ON THE TARGET'S OWN STATES (what the free-space validation set measures), next
to the source model's error on the same transitions (``--model``).

``--plot A.json B.json ... --out fig.png`` draws, from finished ``--target-data`` results, the
distributions of the physics gap and of the source model's error with gamma (no simulation).
"""

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from focus_drake.paths import resolve_model_path

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
REPO = Path(__file__).resolve().parent.parent
ORIGINAL_GAMMA = 0.08  # the original's rope gamma, reported next to the calibrated one

PARAMETER_SETS = [  # (bending stiffness N m / rad, joint damping N m s / rad, friction)
    (0.0, 0.01, 0.5),  # the source rope itself: noise floor
    (0.0, 0.1, 0.8),
    (0.2, 0.1, 0.8),
    (1.0, 0.1, 0.8),  # the target rope (diagrams/target_rope.yaml)
    (5.0, 0.1, 0.8),
]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--transitions", type=int, default=25)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(REPO / "runs" / "dynamics_gap.json"))
    p.add_argument("--target-data", default=None, help="target dataset folder (other direction)")
    p.add_argument("--plot", nargs="+", default=None,
                   help="finished --target-data result JSONs to draw into --out (a PNG); no simulation")
    p.add_argument("--model", default="source_rope",
                   help="source model: a checkpoint file or a shipped model's name (default source_rope); "
                        "its calibrated gamma is the threshold reported")
    args = p.parse_args()
    if args.plot:
        return plot(args.plot, args.out)
    try:
        args.model_path = str(resolve_model_path(args.model))
    except FileNotFoundError as exc:
        print(f"dynamics_gap: --model: {exc}", file=sys.stderr)
        return 2
    if args.target_data and not (Path(args.target_data) / "manifest.json").exists():
        print(f"dynamics_gap: --target-data: {args.target_data} is not a dataset folder (no manifest.json)",
              file=sys.stderr)
        return 2
    if args.target_data:
        return on_target_states(args)
    from focus_drake.data import atomic_write_json
    from focus_drake.domains.base import get_domain
    from focus_drake.rope.env import RopeEnvironment
    from focus_drake.rope.scenario import load_scenario

    domain = get_domain("rope")
    gamma, gamma_source = _calibrated_gamma(args.model_path, domain)
    print(f"gamma {gamma:.4g} ({gamma_source})", flush=True)
    source = RopeEnvironment(load_scenario("source_rope"))
    rng = np.random.default_rng(args.seed)
    previous, transitions = None, []
    while len(transitions) < args.transitions:
        action, disp = source.sample_random_action(rng, previous)
        tr = source.step(action)
        previous = disp if tr.feasible else None
        if tr.feasible:
            transitions.append(tr)
    results = []
    for stiffness, damping, friction in PARAMETER_SETS:
        text = (f"name: gap\nrope: {{bending_stiffness: {stiffness}, joint_damping: {damping}, "
                f"friction: {friction}}}")
        env = RopeEnvironment(load_scenario("gap.yaml", text=text))
        gaps = []
        for tr in transitions:
            s = tr.state
            env.reset(*env.domain.gripper_positions(s), settle_time=0.0)
            pc = env.station.plant.GetMyMutableContextFromRoot(env.context)
            env.station.rope.set_points(env.station.plant, pc, env.domain.rope_points(s))
            env.simulator.Initialize()
            other = env.step(tr.action)
            gaps.append(float(domain.distance(other.next_state[None], tr.next_state[None])[0]))
        gaps = np.array(gaps)
        row = {"bending_stiffness": stiffness, "joint_damping": damping, "friction": friction,
               "mean": float(gaps.mean()), "median": float(np.median(gaps)),
               "p90": float(np.quantile(gaps, 0.9)),
               "fraction_below_gamma": float(np.mean(gaps < gamma)),
               "fraction_below_0.08": float(np.mean(gaps < ORIGINAL_GAMMA))}
        results.append(row)
        print(f"stiffness {stiffness:4.1f} damping {damping:5.2f} friction {friction:.1f}: gap mean "
              f"{row['mean']:.4f} m, median {row['median']:.4f} m, below gamma {row['fraction_below_gamma']:.2f} "
              f"(below 0.08: {row['fraction_below_0.08']:.2f})", flush=True)
    atomic_write_json(Path(args.out), {"transitions": args.transitions, "seed": args.seed, "gamma": gamma,
                                       "gamma_source": gamma_source, "results": results})
    print(f"written: {args.out}")
    return 0


def on_target_states(args) -> int:
    import torch

    from focus_drake.data import atomic_write_json, load_transitions
    from focus_drake.domains.base import get_domain
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.rope.env import RopeEnvironment
    from focus_drake.rope.scenario import load_scenario

    torch.set_num_threads(1)
    domain = get_domain("rope")
    data = load_transitions(args.target_data)
    ok = ~data.contact & (data.extra.get("tracking_error", np.zeros(len(data))) < 0.005)
    idx = np.random.default_rng(args.seed).choice(np.flatnonzero(ok), size=min(args.transitions, ok.sum()),
                                                  replace=False)
    # The source rope and grippers, with a workspace around the target scene's (and the grippers'
    # initial positions inside it: the scenario checks them; every state is reset below anyway).
    source = RopeEnvironment(load_scenario("gap.yaml", text=(
        "name: gap\nworkspace: {lower: [0.2, -0.8, 0.2], upper: [1.4, 0.8, 1.4]}\n"
        "grippers: {left_initial: [0.62, 0.18, 0.9], right_initial: [0.62, -0.18, 0.9]}")))
    model = load_dynamics(args.model_path, domain)
    gamma, gamma_source = _calibrated_gamma(args.model_path, domain, model)
    print(f"gamma {gamma:.4g} ({gamma_source})", flush=True)
    gaps, errors = [], []
    for i in idx:
        s = data.states[i]
        source.reset(*source.domain.gripper_positions(s), settle_time=0.0)
        pc = source.station.plant.GetMyMutableContextFromRoot(source.context)
        source.station.rope.set_points(source.station.plant, pc, source.domain.rope_points(s))
        source.simulator.Initialize()
        tr = source.step(data.actions[i])
        gaps.append(float(domain.distance(tr.next_state[None], data.next_states[i][None])[0]))
        errors.append(float(domain.distance(model.predict(s[None], data.actions[i][None]),
                                            data.next_states[i][None])[0]))
    gaps = np.array(gaps)
    errors = np.array(errors)
    row = {"target_data": args.target_data, "transitions": int(len(idx)), "seed": args.seed,
           "model": args.model_path, "gamma": gamma, "gamma_source": gamma_source,
           "gap_mean": float(gaps.mean()), "gap_median": float(np.median(gaps)),
           "gap_p90": float(np.quantile(gaps, 0.9)),
           "gap_below_gamma": float(np.mean(gaps < gamma)), "gap_below_0.08": float(np.mean(gaps < ORIGINAL_GAMMA)),
           "model_error_mean": float(errors.mean()), "model_error_median": float(np.median(errors)),
           "model_error_below_gamma": float(np.mean(errors < gamma)),
           "model_error_below_0.08": float(np.mean(errors < ORIGINAL_GAMMA)),
           "gaps": gaps.tolist(), "model_errors": errors.tolist()}
    print(f"source physics on {len(idx)} free-space target transitions: gap mean {row['gap_mean']:.3f} m, "
          f"median {row['gap_median']:.3f} m, below gamma {row['gap_below_gamma']:.2f} "
          f"(below 0.08: {row['gap_below_0.08']:.2f}); source model error mean {row['model_error_mean']:.3f} m, "
          f"median {row['model_error_median']:.3f} m, below gamma {row['model_error_below_gamma']:.2f}")
    atomic_write_json(Path(args.out), row)
    print(f"written: {args.out}")
    return 0


def plot(paths, out) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = []
    for path in paths:
        try:
            row = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            print(f"dynamics_gap: --plot: cannot read {path}: {exc}", file=sys.stderr)
            return 2
        if "gaps" not in row:
            print(f"dynamics_gap: --plot: {path} is not a --target-data result with per-transition values",
                  file=sys.stderr)
            return 2
        rows.append((Path(path).stem, row))
    fig, axes = plt.subplots(1, len(rows), figsize=(5 * len(rows), 3.8), squeeze=False)
    for ax, (name, row) in zip(axes[0], rows):
        gaps, errors = np.array(row["gaps"]), np.array(row["model_errors"])
        bins = np.linspace(0, max(0.3, float(np.quantile(np.r_[gaps, errors], 0.95))), 31)
        ax.hist(np.clip(gaps, 0, bins[-1]), bins=bins, alpha=0.6,
                label=f"source physics vs target (mean {gaps.mean():.3f})")
        ax.hist(np.clip(errors, 0, bins[-1]), bins=bins, alpha=0.6,
                label=f"source model error (mean {errors.mean():.3f})")
        ax.axvline(row["gamma"], color="k", ls="--", lw=0.8, label=f"gamma {row['gamma']:.3f}")
        ax.set_xlabel("one-step distance on free-space target transitions (m; last bin: >=)")
        ax.set_ylabel("transitions")
        ax.set_title(f"{name}: {Path(row['target_data']).name}, n = {row['transitions']}", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)
    print(f"written: {out}")
    return 0


def _calibrated_gamma(model_path: str, domain, model=None):
    """gamma and where it came from: the checkpoint's calibrated value, else the domain's."""
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.thresholds import resolve_thresholds

    model = model if model is not None else load_dynamics(model_path, domain)
    t = resolve_thresholds(model, domain, checkpoint=model_path)
    return t["gamma"], t["gamma_source"]


if __name__ == "__main__":
    sys.exit(main())
