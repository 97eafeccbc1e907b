"""The planner with each inverse-kinematics backend: same tasks, same seeds, identical plans.

    .venv/bin/python benchmarks/planner_ik_backends.py [--pair focus_it7] [--no-mde] [--goals 12]

Plans the engine-bay tasks of ``benchmarks/planner_speed.py --pair NAME`` (the online study's
dynamics model, its MDE unless ``--no-mde``, the study's scene and planner settings) once with
the compiled IK kernel (``IkSettings.backend="numba"``) and once with the numpy reference,
alternating the order per task so that a change of machine load hits both alike. The planner's
clock is lifted (120 s) so that the extension budget, not the time, ends growth: the two plans of
a task must then be bit-identical (the backends give the same reachability flags), which is
checked. Prints the load average, per task the plan and IK seconds, then ``name value`` lines:
per backend ``plan_seconds_total_*``, ``median_plan_seconds_*``, ``ik_seconds_total_*``,
``ik_share_*`` (of the plan time), ``ik_ms_per_call_*``; ``plan_speedup`` (numpy over numba total
plan time), ``median_task_plan_speedup`` (the median over tasks of the per-task ratio: robust to a
load spike during one plan), ``ik_speedup`` and ``identical_plans`` (of the tasks). First-use
costs (compiling or loading numba kernels, torch's warm-up) are paid by an untimed short plan.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

import planner_speed as P

BACKENDS = ("numba", "numpy")


class TimedKinematics:
    """Wraps a RobotKinematics' ``reachable`` to count its calls and seconds."""

    def __init__(self, kinematics):
        self.kinematics = kinematics
        self.inner = kinematics.reachable
        self.seconds, self.calls, self.items = 0.0, 0, 0
        kinematics.reachable = self

    def __call__(self, left, right, q_seed=None):
        start = time.perf_counter()
        out = self.inner(left, right, q_seed)
        self.seconds += time.perf_counter() - start
        self.calls += 1
        self.items += len(out)
        return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pair", choices=sorted(P.PAIRS), default="focus_it7")
    parser.add_argument("--no-mde", action="store_true", help="plan without the MDE")
    parser.add_argument("--goals", type=int, default=12, help="number of tasks (default 12)")
    args = parser.parse_args(argv)
    from focus_drake.planning.rrt import PlannerConfig, plan
    from focus_drake.rope import kinematics as K
    from focus_drake.threads import use_thread_policy

    use_thread_policy(1)
    # Every RobotKinematics the scene builds, to switch their backend and time them.
    built = []
    original_init = K.RobotKinematics.__init__

    def recording_init(self, *a, **k):
        original_init(self, *a, **k)
        built.append(self)

    K.RobotKinematics.__init__ = recording_init
    bench_args = P.parse_args(["--pair", args.pair, "--goals", str(args.goals)])
    domain = P.get_domain("rope")
    try:
        pair_planner = P.apply_pair(bench_args)
        dynamics, mde, label = P.load_models(bench_args, domain)
        starts, goals, feasible, sampler, kwargs = P.load_problem(bench_args, domain, mde)
    except P.BenchmarkError as err:
        print(f"planner_ik_backends: cannot run: {err}", file=sys.stderr)
        return 2
    finally:
        K.RobotKinematics.__init__ = original_init
    if not built:
        print("planner_ik_backends: the scene has no robot kinematics", file=sys.stderr)
        return 2
    if args.no_mde:
        mde = None
    config = dataclasses.replace(PlannerConfig(), **dict(pair_planner, time_limit_s=120.0))
    timers = [TimedKinematics(k) for k in built]
    for timer in timers:  # the kernel's first-use compile (or cache load) is not timed
        timer.inner(np.zeros((1, 3)), np.zeros((1, 3)))
    # First-use costs (numba kernels of the IK and the MDE, torch) outside the timed plans: a
    # short plan with each backend.
    for backend in BACKENDS:
        for timer in timers:
            timer.kinematics.settings = dataclasses.replace(timer.kinematics.settings,
                                                            backend=backend)
        plan(starts[0], goals[0], dynamics, mde, feasible, sampler, domain,
             dataclasses.replace(config, max_extensions=64), np.random.default_rng(1), **kwargs)
    load = os.getloadavg()
    print(f"models: {label}; {'no MDE' if mde is None else 'with the MDE'}; {len(goals)} tasks; "
          f"K = {config.num_candidates}, E = {config.extensions_per_round}, max_extensions "
          f"{config.max_extensions}; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
          f"({os.cpu_count()} cores)", flush=True)
    figures = {b: dict(plan=[], ik=0.0, calls=0, items=0, reached=0) for b in BACKENDS}
    identical = 0
    for g, goal in enumerate(goals):
        results = {}
        for backend in BACKENDS if g % 2 == 0 else BACKENDS[::-1]:
            for timer in timers:
                timer.kinematics.settings = dataclasses.replace(timer.kinematics.settings,
                                                                backend=backend)
                timer.seconds, timer.calls, timer.items = 0.0, 0, 0
            start = time.perf_counter()
            results[backend] = plan(starts[g], goal, dynamics, mde, feasible, sampler, domain,
                                    config, np.random.default_rng((0, g)), **kwargs)
            f = figures[backend]
            f["plan"].append(time.perf_counter() - start)
            f["ik"] += sum(t.seconds for t in timers)
            f["calls"] += sum(t.calls for t in timers)
            f["items"] += sum(t.items for t in timers)
            f["reached"] += bool(results[backend].reached_goal)
        a, b = results["numba"], results["numpy"]
        same = (np.array_equal(a.actions, b.actions) and a.stats.extensions == b.stats.extensions
                and a.stats.propagations == b.stats.propagations)
        identical += same
        print(f"task {g}: plan s numba {figures['numba']['plan'][-1]:.2f}, numpy "
              f"{figures['numpy']['plan'][-1]:.2f}; identical plans {same}", flush=True)
    load = os.getloadavg()
    print(f"load average at the end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    for backend, f in figures.items():
        total = sum(f["plan"])
        print(f"{backend}: reached {f['reached']}/{len(goals)}, {f['calls']} IK calls, "
              f"{f['items'] / max(f['calls'], 1):.1f} targets per call")
        print(f"plan_seconds_total_{backend} {total:.3f}")
        print(f"median_plan_seconds_{backend} {np.median(f['plan']):.3f}")
        print(f"ik_seconds_total_{backend} {f['ik']:.3f}")
        print(f"ik_share_{backend} {f['ik'] / total:.3f}")
        print(f"ik_ms_per_call_{backend} {1e3 * f['ik'] / max(f['calls'], 1):.3f}")
    numba, numpy_ = figures["numba"], figures["numpy"]
    print(f"plan_speedup {sum(numpy_['plan']) / sum(numba['plan']):.2f}")
    paired = np.array(numpy_["plan"]) / np.array(numba["plan"])
    print(f"median_task_plan_speedup {np.median(paired):.2f}")
    print(f"ik_speedup {numpy_['ik'] / max(numba['ik'], 1e-12):.2f}")
    print(f"identical_plans {identical}/{len(goals)}")
    return 0 if identical == len(goals) else 4


if __name__ == "__main__":
    sys.exit(main())
