"""focus-drake collect: random-action transitions in a scene, one file per trajectory."""

from __future__ import annotations


def add_arguments(p):
    from focus_drake.paths import shipped_scenarios_text

    p.add_argument("--scenario", required=True,
                   help=f"scenario YAML (a path, or a shipped name: {shipped_scenarios_text()})")
    p.add_argument("--trajectories", type=int, required=True, help="number of trajectories")
    p.add_argument("--out", required=True, help="dataset folder (created)")
    p.add_argument("--actions", type=int, default=None,
                   help="actions per trajectory (default: the scenario's, 100)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted collection in --out, keeping what it has")
    p.add_argument("--record", default=None, metavar="HTML",
                   help="also write a self-contained Meshcat HTML replay of the first trajectory (default: none)")
    p.add_argument("--record-actions", type=int, default=20,
                   help="how many actions of the first trajectory to record (default 20)")
    p.add_argument("--workers", type=int, default=1,
                   help="parallel processes (the dataset is the same for any number; default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from focus_drake.runs.collect import collect_dataset
    from focus_drake.viz import replay_line

    recorded = []
    manifest = collect_dataset(args.scenario, args.trajectories, args.out, seed=args.seed,
                               actions_per_trajectory=args.actions,
                               progress=not args.no_progress, resume=args.resume,
                               record=args.record, record_actions=args.record_actions,
                               workers=args.workers, on_recorded=lambda *replay: recorded.append(replay))
    print(f"{manifest['trajectories']} trajectories, {manifest['transitions']} transitions "
          f"({manifest['contact_transitions']} with contact) in {args.out}")
    if recorded:
        print(replay_line(*recorded[0]))
    elif args.record:
        print(f"no replay written to {args.record}: every trajectory was already in {args.out} "
              "(--record records the first trajectory this command collects)")
    return 0


def resume_hint(args) -> str:
    """What continues an interrupted collection (the CLI's line after Ctrl-C): every finished
    trajectory is kept."""
    again = "the same command" if args.resume else "the same command with --resume"
    return f"{again} continues the collection in {args.out}"
