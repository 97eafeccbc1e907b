"""focus-drake view: a live Meshcat of a scene (prints its URL), or an HTML replay."""

from __future__ import annotations

import sys
import time


def add_arguments(p):
    p.add_argument("--scenario", required=True, help="scenario YAML (path or shipped name)")
    p.add_argument("--record", default=None, metavar="HTML",
                   help="write a self-contained HTML replay of --actions random actions and exit")
    p.add_argument("--actions", type=int, default=10, help="random actions to execute (default 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--port", type=int, default=None, help="Meshcat port (default: first free from 7000)")
    p.add_argument("--duration", type=float, default=None,
                   help="keep the live server up this many seconds (default: until Ctrl-C)")


def run(args) -> int:
    import numpy as np

    from focus_drake.collect import make_environment
    from focus_drake.scenario import ScenarioError
    from focus_drake.viz import save_recording, start_meshcat

    meshcat = start_meshcat(args.port)
    try:
        env = make_environment(args.scenario, meshcat=meshcat)
    except (ScenarioError, FileNotFoundError) as exc:
        print(f"focus-drake view: {exc}", file=sys.stderr)
        return 2
    print(f"Meshcat: {meshcat.web_url()}", flush=True)
    rng = np.random.default_rng(args.seed)
    if args.record:
        env.station.visualizer.StartRecording(False)
    previous = None
    for _ in range(args.actions):
        action, disp = env.sample_random_action(rng, previous)
        tr = env.step(action)
        previous = disp if tr.feasible else None
    if args.record:
        path = save_recording(env.station, args.record)
        print(f"replay: {path}")
        return 0
    print("Serving the scene; Ctrl-C to stop.", flush=True)
    try:
        t_end = None if args.duration is None else time.time() + args.duration
        while t_end is None or time.time() < t_end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    return 0
