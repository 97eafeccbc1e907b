"""Where a target-scene step's wall time goes: the plant (SAP + geometry), the diff-IK QP, Python.

    .venv/bin/python benchmarks/target_scene_profile.py [--scenario target_rope_bay2]
        [--actions 12] [--seed 0] [--cprofile]

Executes random actions (as ``sim_speed.py``) and splits the wall time of ``env.step`` into
the controller's and the sensors' Python callbacks (each callback's own time, the nested
callbacks and the QP taken out), the diff-IK QP (the ``commanded_velocity`` evaluation inside
the supervisor's update: Drake's C++ program build and OSQP solve), and the rest of
``Simulator.AdvanceTo`` (the MultibodyPlant's discrete update: geometry queries and the SAP
solve, plus Drake's event dispatch). It then times single pieces on the scene's current
state: one plant step alone (the plant's unrestricted update), the point-pair query, one
idle step and one moving step of the whole diagram. With ``--cprofile`` it also prints the
20 functions with the largest own time.

Prints ``name value`` lines: ``ms_per_step`` (wall per 10 ms plant step), the share of each
part (``share_plant_and_drake``, ``share_diff_ik_qp``, ``share_python``), the single-piece
timings in microseconds, and ``load_average_1min`` (start and end).
"""

import argparse
import cProfile
import functools
import io
import os
import pstats
import sys
import time
from collections import defaultdict

import numpy as np

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
os.environ.setdefault("OMP_NUM_THREADS", "1")

_OWN = defaultdict(float)
_CALLS = defaultdict(int)
_STACK = []


def _timed(name, f):
    """``f`` with its own wall time (nested timed calls excluded) added to _OWN[name]."""
    @functools.wraps(f)
    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        _STACK.append(0.0)
        try:
            return f(*args, **kwargs)
        finally:
            dt = time.perf_counter() - t
            _OWN[name] += dt - _STACK.pop()
            _CALLS[name] += 1
            if _STACK:
                _STACK[-1] += dt
    return wrapper


class _Proxy:
    """Forwards everything to ``inner`` except the one method it times."""

    def __init__(self, inner, method, name):
        self._inner = inner
        setattr(self, method, _timed(name, getattr(inner, method)))

    def __getattr__(self, key):
        return getattr(self._inner, key)


def _instrument_classes():
    from focus_drake.rope.systems import bimanual_controller, rope_sensor

    for cls, names in ((bimanual_controller._MotionSupervisor,
                        [m for m in vars(bimanual_controller._MotionSupervisor)
                         if m.startswith(("_update", "_calc_"))]),
                       (rope_sensor.RopeStateSensor, ["_calc_rope", "_calc_grippers"]),
                       (rope_sensor.RopeContactSensor, ["_calc"])):
        for m in names:
            setattr(cls, m, _timed(f"python {cls.__name__}.{m}", getattr(cls, m)))


def _per_call_us(f, n):
    f()
    t = time.perf_counter()
    for _ in range(n):
        f()
    return 1e6 * (time.perf_counter() - t) / n


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="target_rope_bay2")
    p.add_argument("--actions", type=int, default=12)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cprofile", action="store_true")
    args = p.parse_args()
    load_start = os.getloadavg()[0]
    _instrument_classes()
    from focus_drake.rope.env import RopeEnvironment

    try:
        env = RopeEnvironment(args.scenario)
    except Exception as exc:  # noqa: BLE001
        print(f"cannot build {args.scenario}: {exc}", file=sys.stderr)
        return 1
    if not env.station.has_robot:
        print(f"{args.scenario}: not a target scene (no robot)", file=sys.stderr)
        return 1
    supervisor = env.station.controller.supervisor
    supervisor._velocity = _Proxy(supervisor._velocity, "Eval", "diff-IK QP")
    simulator = env.simulator
    env.simulator = _Proxy(simulator, "AdvanceTo", "plant and Drake (AdvanceTo less the above)")
    _OWN.clear()
    _CALLS.clear()
    step = _timed("python env.step", env.step)
    profile = cProfile.Profile() if args.cprofile else None
    rng = np.random.default_rng(args.seed)
    previous, executed, moving_s, settle_s = None, 0, 0.0, 0.0
    t_sim, t_wall = env.context.get_time(), time.perf_counter()
    while executed < args.actions:
        action, disp = env.sample_random_action(rng, previous)
        t_step = env.context.get_time()
        if profile:
            profile.enable()
        tr = step(action)
        if profile:
            profile.disable()
        previous = disp if tr.feasible else None
        if tr.feasible:
            executed += 1
            settle_s += tr.info["settle_seconds"]
            moving_s += env.context.get_time() - t_step - tr.info["settle_seconds"]
    wall = time.perf_counter() - t_wall
    sim = env.context.get_time() - t_sim
    dt = env.scenario.plant_config.time_step
    env.simulator = simulator
    supervisor._velocity = supervisor._velocity._inner
    print(f"{args.scenario}: {executed} actions, {sim:.2f} s simulated ({moving_s:.2f} s moving, "
          f"{settle_s:.2f} s settling; {sim / dt:.0f} plant steps) in {wall:.2f} s")
    total = sum(_OWN.values())
    for name, seconds in sorted(_OWN.items(), key=lambda kv: -kv[1]):
        print(f"  {name:60s} {seconds:7.3f} s {100 * seconds / total:5.1f} %  calls {_CALLS[name]}")
    python = sum(v for k, v in _OWN.items() if k.startswith("python"))
    if profile:
        s = io.StringIO()
        pstats.Stats(profile, stream=s).sort_stats("tottime").print_stats(20)
        print(s.getvalue())

    # Single pieces on the current state.
    plant, context = env.station.plant, env.context
    plant_context = plant.GetMyMutableContextFromRoot(context)
    x = plant.GetPositionsAndVelocities(plant_context)
    scratch = plant.CreateDefaultContext()

    def plant_step():
        plant.SetPositionsAndVelocities(plant_context, x)  # invalidates the step's caches
        plant.CalcForcedUnrestrictedUpdate(plant_context, scratch.get_mutable_state())

    query = plant.get_geometry_query_input_port()

    def point_pairs():
        plant.SetPositionsAndVelocities(plant_context, x)
        query.Eval(plant_context).ComputePointPairPenetration()

    def diagram_step():
        simulator.AdvanceTo(context.get_time() + dt)

    plant_us = _per_call_us(plant_step, 100)
    pairs_us = _per_call_us(point_pairs, 100)
    idle_us = _per_call_us(diagram_step, 100)
    g = env.gripper_positions
    env._action_port.FixValue(context, g + np.array([0.05, 0.0, -0.05, 0.05, 0.0, -0.05]))
    moving_us = _per_call_us(diagram_step, 40)
    env._action_port.FixValue(context, g)
    print(f"ms_per_step {1e3 * wall / (sim / dt):.3f}")
    print(f"real_time_factor {sim / wall:.2f}")
    print(f"share_plant_and_drake {_OWN['plant and Drake (AdvanceTo less the above)'] / total:.3f}")
    print(f"share_diff_ik_qp {_OWN['diff-IK QP'] / total:.3f}")
    print(f"share_python {python / total:.3f}")
    print(f"plant_step_alone_us {plant_us:.0f}")
    print(f"point_pair_query_us {pairs_us:.0f}")
    print(f"diagram_step_idle_us {idle_us:.0f}")
    print(f"diagram_step_moving_us {moving_us:.0f}")
    print(f"load_average_1min_start {load_start:.2f}")
    print(f"load_average_1min_end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
