"""focus-drake view: a live Meshcat of a scene (prints its URL), an HTML replay of random
actions, or the replay of a recorded episode of an online run.

    focus-drake view --scenario target_rope                      # live: workspace box, task goals
    focus-drake view --scenario source_rope --record scene.html  # 10 random actions, recorded (box, goals)
    focus-drake view --run runs/focus_seed0 --episode 3 --record episode3.html
    focus-drake view --run runs/focus_seed0 --eval-iteration 5 --episode 0   # an evaluation episode

The episode replay (a run of any domain: rope, watering) re-simulates the episode's executed
actions from its task's start and shows the plans the run recorded (RRT trees coloured by the
MDE's predicted error: green below d_max, red above; the planned rope, or the planned container
as a green stick, over the executed one) and the goal.
"""

from __future__ import annotations

import sys
import time


def add_arguments(p):
    from focus_drake.paths import shipped_scenarios_text

    p.add_argument("--scenario", default=None,
                   help=f"scenario YAML (a path, or a shipped name: {shipped_scenarios_text()}) to show "
                        "live, or to replay with --record (default: none; give it or --run)")
    p.add_argument("--run", default=None, metavar="DIR",
                   help="an online run folder: replay its episode --episode (default: none)")
    p.add_argument("--episode", type=int, default=None, help="episode number in --run (required with --run)")
    p.add_argument("--eval-iteration", type=int, default=None, metavar="IT",
                   help="with --run: replay evaluation episode --episode of iteration IT "
                        "(focus-drake evaluate) instead of an online episode (default: an online episode)")
    p.add_argument("--record", default=None, metavar="HTML",
                   help="write a self-contained HTML replay and exit (with --scenario: of "
                        "--actions random actions; with --run: of the episode; default: --scenario: none, "
                        "the live Meshcat only; --run: episode_NNNNNN.html, then the live Meshcat)")
    p.add_argument("--actions", type=int, default=10, help="random actions to execute (default 10)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the random actions (default 0)")
    p.add_argument("--port", type=int, default=None, help="Meshcat port (default: first free from 7000)")
    p.add_argument("--duration", type=float, default=None,
                   help="keep the live server up this many seconds (default: until Ctrl-C)")


def _serve(duration) -> None:
    if duration is None:
        print("Serving the scene; Ctrl-C to stop.", flush=True)
    else:  # the server stops by itself: say when, not how to stop it
        print(f"Serving the scene for {duration:g} s.", flush=True)
    try:
        t_end = None if duration is None else time.time() + duration
        while t_end is None or time.time() < t_end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass


def _replay_run(args, meshcat) -> int:
    from focus_drake.domains.base import unit_suffix
    from focus_drake.runs.online.config import RunError
    from focus_drake.runs.episode_replay import replay_recorded_episode
    from focus_drake.viz import replay_line

    out = args.record or f"episode_{args.episode:06d}.html"
    try:
        summary = replay_recorded_episode(args.run, args.episode, out, meshcat=meshcat,
                                          evaluation_iteration=args.eval_iteration)
    except (RunError, FileNotFoundError, ValueError) as exc:
        print(f"focus-drake view: {exc}", file=sys.stderr)
        return 2
    unit = unit_suffix(summary["state_unit"])
    print(f"episode {args.episode} ({summary['task']}): {summary['transitions']} transitions, "
          f"{summary['plans']} plans, success {summary['success']}; re-simulated states within "
          f"{summary['max_state_deviation']:.2g}{unit} of the recorded ones")
    if summary["max_state_deviation"] > 1e-3:
        print("  (the scene differs from the one the run used: the replay shows today's physics)")
    print(replay_line(out, summary["duration"]))
    if args.record is None:
        _serve(args.duration)
    return 0


def run(args) -> int:
    import numpy as np

    from focus_drake.domains.registry import make_environment
    from focus_drake.errors import ScenarioError
    from focus_drake.viz import frame_scene, replay_line, save_recording, start_meshcat

    # --run / --episode / --scenario were checked (the episode's files too) before this
    # (focus_drake.commands.arguments), so that no server starts for bad input.
    meshcat = start_meshcat(args.port)
    if not args.record:  # it serves: where to look (with --record it writes the file and exits)
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    if args.run is not None:
        return _replay_run(args, meshcat)
    try:
        env = make_environment(args.scenario, meshcat=meshcat)
    except (ScenarioError, FileNotFoundError) as exc:
        print(f"focus-drake view: {exc}", file=sys.stderr)
        return 2
    from focus_drake.replay_style import least_hidden_direction
    from focus_drake.runs.episode_replay import replay_style

    style = replay_style(env)  # the points the camera frames, the goals and what is drawn per tick
    # The tasks' goals as the scene shows them (the rope: the workspace box and every task's
    # goal; the watering: the goal frame in the target container), drawn before the recording
    # starts: a replay keeps them (it animates transforms of the objects that exist).
    goals = style.draw_scene_goals(env)
    goals = np.zeros((0, 3)) if goals is None else np.reshape(goals, (-1, 3))
    start = style.state_points(env, env.observe()[None])
    if start is not None:  # the rope, the grippers and every goal; the containers and the target's box
        frame_scene(meshcat, env.scenario, np.vstack([start, goals]))
    rng = np.random.default_rng(args.seed)
    if args.record:
        env.station.visualizer.StartRecording(False)
    style.start(env)  # the watering: the water, redrawn every control tick
    previous = None
    seen = [env.observe()]
    try:
        for _ in range(args.actions):
            action, disp = env.sample_random_action(rng, previous)
            tr = env.step(action)
            previous = disp if tr.feasible else None
            seen.append(tr.next_state)
    finally:
        style.finish(env)
    if args.record:
        frame, direction = style.state_points(env, np.asarray(seen, float)), None
        if frame is not None:
            frame = np.vstack([frame, goals])
            # From where the scene (the robot and the engine bay, the plant) hides the least of
            # the final state's points and every task's goal, as a replay's camera; each goal
            # weighs as one point (a replay's one goal weighs as the whole rope: here that would
            # give up the rope to show more of a dozen goals).
            direction = least_hidden_direction(style, env, style.state_points(env, np.asarray(seen[-1:], float)),
                                               goals, frame, goal_weight=1.0)
        path = save_recording(env.station, args.record, frame_points=frame, direction=direction)
        print(replay_line(path, env.context.get_time()))
        return 0
    _serve(args.duration)
    return 0
