"""A closed plan-execute-replan loop in ONE Drake diagram, simulated with a Simulator.

    DRAKE_ALLOW_NETWORK=meshcat python examples/plan_execute_replan.py --record loop.html

Systems (all in one DiagramBuilder):

* the source rope station (``MakeRopeStation``: two floating grippers, their driver as the
  controller, the rope);
* ``RRTPlannerSystem``: plans with the learned dynamics and the MDE whenever its
  ``plan_request`` input rises;
* ``PlanExecutor``: feeds the plan's actions to the station one at a time; holds the grippers
  where they are until the first plan, and raises ``plan_done`` (wired to ``plan_request``)
  one settle time (1 s) after a plan's last action, so each plan starts from a settled rope;
* ``LearnedDynamicsSystem`` and ``ModelDeviationEstimatorSystem``: the model's prediction for
  the action being executed and the MDE's predicted error of it, logged.

Models: the shipped pair if it is there, ``models/pretrained/source_rope.pt`` and the MDE
trained for it, ``models/pretrained/bay_rope_mde.pt`` (its data card ``bay_rope_mde.md``). That
MDE learned source_rope's errors on the engine bay's rope (``target_rope_soft``); this example's
scene is the free-space source station, so the MDE is given the source scene's (empty) voxels and
judges edges it was not trained on: expect it to be strict. The systems check the pairing
(``focus_drake.learning.pairing``): another dynamics model with this MDE is refused. Otherwise (or
with ``--quick-model``) a small dynamics MLP trained in a few seconds on transitions of the
analytic rope model (``focus_drake.rope.analytic``) and a quick MDE on that model's errors:
stand-ins that show the wiring, not the paper's models; the output says which it used.
"""

import argparse
import time

import numpy as np
import torch
from pydrake.geometry import Meshcat, MeshcatParams, MeshcatVisualizer
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from focus_drake.data import Transitions
from focus_drake.rope.station import MakeRopeStation
from focus_drake.domains.base import get_domain
from focus_drake.learning.checkpoint import load_dynamics
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.mde.config import MDEConfig
from focus_drake.learning.mde.dataset import MDEDataset
from focus_drake.learning.mde.estimator import ModelDeviationEstimator
from focus_drake.learning.trainer import TrainConfig, pretrain
from focus_drake.learning.thresholds import model_d_max
from focus_drake.paths import pretrained_dir
from focus_drake.rope.analytic import AnalyticRopeDynamics
from focus_drake.planning.rrt import PlannerConfig
from focus_drake.rope.env import RopeEnvironment
from focus_drake.systems import (LearnedDynamicsSystem, ModelDeviationEstimatorSystem,
                                 PlanExecutor, RRTPlannerSystem)
from focus_drake.viz import frame_scene


def analytic_transitions(scenario, n: int, seed: int = 0) -> Transitions:
    """``n`` random transitions of the analytic rope around the scenario's start."""
    rng = np.random.default_rng(seed)
    rope = AnalyticRopeDynamics(scenario.rope.length, scenario.rope.num_points)
    start = np.concatenate([scenario.grippers.left_initial, scenario.grippers.right_initial])
    grippers = start + rng.uniform(-0.15, 0.15, (n, 6))
    states = rope.state_from_grippers(grippers[:, :3], grippers[:, 3:])
    direction = rng.standard_normal((n, 2, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    actions = grippers + (direction * rng.uniform(0, 0.1, (n, 2, 1))).reshape(n, 6)
    next_states = rope.predict(states, actions)
    zeros = np.zeros(n, dtype=int)
    return Transitions(states, actions, next_states, zeros.astype(bool), np.arange(n), zeros, {})


SHIPPED_MDE = "bay_rope_mde"  # trained for source_rope (models/pretrained/bay_rope_mde.md)


def make_models(scenario, quick: bool, seed: int = 0):
    """(dynamics, mde, where the dynamics came from, where the MDE came from)."""
    domain = get_domain("rope")
    torch.manual_seed(seed)
    shipped = pretrained_dir() / "source_rope.pt"  # what --pretrained source_rope names
    shipped_mde = pretrained_dir() / f"{SHIPPED_MDE}.pt"
    if shipped.exists() and shipped_mde.exists() and not quick:
        mde = ModelDeviationEstimator.load(SHIPPED_MDE, domain)  # a shipped name, as load_dynamics
        mde.set_scene(None)  # this station's free space, not the engine bay it was trained in
        return (load_dynamics(shipped, domain), mde, str(shipped),
                f"the shipped {SHIPPED_MDE}, trained for source_rope on engine-bay data "
                f"(target_rope_soft) and used here in free space: strict")
    data = analytic_transitions(scenario, 3000, seed)
    dynamics = DynamicsModel(domain, DynamicsConfig(hidden=(64, 64)))
    pretrain(dynamics, data, domain, TrainConfig(epochs=4, batch_size=64, threads=1, seed=seed))
    mde = ModelDeviationEstimator(domain, MDEConfig(use_voxels=False, mlp_hidden=(64, 64),
                                                    head_hidden=32), seed=seed)
    mde.train(MDEDataset.from_transitions(data, domain, dynamics.predict), epochs=2, seed=seed)
    mde.record_dynamics(dynamics)  # its labels are this model's errors
    return (dynamics, mde, "quick stand-in trained on the analytic rope model",
            "quick stand-in (2 epochs on the stand-in model's errors on the analytic rope)")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--duration", type=float, default=12.0, help="simulated seconds")
    parser.add_argument("--goal-offset", type=float, nargs=3, default=[0.10, 0.0, 0.08], metavar=("DX", "DY", "DZ"),
                        help="goal = the rope's middle at the start + this, m")
    parser.add_argument("--max-extensions", type=int, default=300, help="planner budget")
    parser.add_argument("--plan-seconds", type=float, default=5.0, help="planner time limit")
    parser.add_argument("--quick-model", action="store_true",
                        help="train the stand-in model even if the shipped one exists")
    parser.add_argument("--record", default=None, metavar="HTML", help="write a Meshcat replay")
    parser.add_argument("--seed", type=int, default=0, help="random seed (models, planner)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # small batched calls: one thread is fastest on a busy machine

    builder = DiagramBuilder()
    station = builder.AddSystem(MakeRopeStation("source_rope", name="station"))
    s, domain = station.scenario, get_domain("rope")
    t0 = time.perf_counter()
    dynamics, mde, origin, mde_origin = make_models(s, args.quick_model, args.seed)
    print(f"models ready in {time.perf_counter() - t0:.1f} s (dynamics: {origin}; MDE: {mde_origin})")

    rest = station.CreateDefaultContext()
    middle = station.GetOutputPort("rope_state").Eval(rest).reshape(-1, 3)[s.rope.num_points // 2]
    goal = middle + np.asarray(args.goal_offset)
    # The scene's planning problem (feasibility: workspace, stretch, obstacles; the action
    # sampler; the planner's projection, targets and action norm), as the online loop uses it.
    problem = RopeEnvironment(s).planning_problem()
    planner = builder.AddNamedSystem("planner", RRTPlannerSystem.from_problem(
        domain, dynamics, mde, problem,
        PlannerConfig(max_extensions=args.max_extensions, time_limit_s=args.plan_seconds,
                      smoothing_tries=5, random_accepts=False,
                      d_max=model_d_max(dynamics, domain)),  # the checkpoint's calibrated d_max
        seed=args.seed, replan_period=0.05))
    executor = builder.AddNamedSystem("executor", PlanExecutor(domain.action_dim, settle_time=1.0))
    # (1 s, the old fixed settle: RopeEnvironment's quasi-static settle, docs/physics.md, is
    # not part of this diagram; the scenario's settle_time is now only its minimum.)
    learned = builder.AddNamedSystem("learned_dynamics", LearnedDynamicsSystem(dynamics))
    # given the dynamics model, the MDE system refuses an MDE trained for another one
    deviation = builder.AddNamedSystem("mde", ModelDeviationEstimatorSystem(mde, dynamics))
    goal_source = builder.AddNamedSystem("goal", ConstantVectorSource(goal))

    rope_state, grippers = station.GetOutputPort("rope_state"), station.GetOutputPort("gripper_positions")
    for system in (planner, learned, deviation):
        builder.Connect(rope_state, system.GetInputPort("rope_state"))
        builder.Connect(grippers, system.GetInputPort("gripper_positions"))
    builder.Connect(grippers, executor.GetInputPort("gripper_positions"))
    builder.Connect(goal_source.get_output_port(), planner.GetInputPort("goal"))
    builder.Connect(planner.GetOutputPort("plan"), executor.GetInputPort("plan"))
    builder.Connect(executor.GetOutputPort("plan_done"), planner.GetInputPort("plan_request"))
    builder.Connect(station.GetOutputPort("action_done"), executor.GetInputPort("action_done"))
    for system in (station, learned, deviation):
        builder.Connect(executor.GetOutputPort("action"), system.GetInputPort("action"))
    builder.Connect(learned.GetOutputPort("predicted_rope_state"),
                    deviation.GetInputPort("predicted_rope_state"))
    builder.Connect(learned.GetOutputPort("predicted_gripper_positions"),
                    deviation.GetInputPort("predicted_gripper_positions"))
    error_log = LogVectorOutput(deviation.GetOutputPort("predicted_error"), builder, publish_period=0.1)
    action_log = LogVectorOutput(executor.GetOutputPort("action"), builder, publish_period=0.05)
    meshcat = visualizer = None
    if args.record:
        meshcat = Meshcat(MeshcatParams(host="127.0.0.1"))
        visualizer = MeshcatVisualizer.AddToBuilder(builder, station.GetOutputPort("query_object"), meshcat)
        from pydrake.geometry import Rgba, Sphere
        from pydrake.math import RigidTransform

        meshcat.SetObject("/goal", Sphere(domain.goal_tolerance), Rgba(0.7, 0.25, 0.95, 0.5))
        meshcat.SetTransform("/goal", RigidTransform(goal))
        # The camera on the hanging rope and the goal, from the scene's side (focus_drake.viz).
        hanging = station.GetOutputPort("rope_state").Eval(rest).reshape(-1, 3)
        frame_scene(meshcat, s, np.vstack([hanging, goal]))

    diagram = builder.Build()
    simulator = Simulator(diagram)
    if visualizer is not None:
        visualizer.StartRecording(False)
    t0 = time.perf_counter()
    simulator.AdvanceTo(args.duration)
    wall = time.perf_counter() - t0

    root = simulator.get_context()
    last_plan = planner.GetOutputPort("plan").Eval(planner.GetMyContextFromRoot(root))
    state = np.concatenate([rope_state.Eval(station.GetMyContextFromRoot(root)),
                            grippers.Eval(station.GetMyContextFromRoot(root))])
    actions = action_log.FindLog(root).data().T
    changes = int(np.any(np.diff(actions, axis=0) != 0, axis=1).sum())
    errors = error_log.FindLog(root).data()[0]
    summary = {"plans": last_plan.serial, "last_plan_actions": last_plan.num_actions,
               "action_changes": changes, "goal": goal,
               "reached_goal": bool(domain.goal_reached(state[None], goal)[0]),
               "predicted_errors": errors, "initial_grippers": actions[0],
               "wall_seconds": wall, "dynamics": origin, "mde": mde_origin}
    print(f"{summary['plans']} plans, {changes} actions sent, goal reached: {summary['reached_goal']}; "
          f"MDE predicted error of the executed actions: median {np.median(errors):.3f} m "
          f"({args.duration:.0f} s simulated in {wall:.1f} s)")
    if changes == 0:
        print(f"the MDE trusted no candidate edge (predicted errors {errors.min():.3f}-{errors.max():.3f} m, "
              f"d_max {model_d_max(dynamics, domain):.4f} m), so every plan was empty; "
              f"--quick-model runs the loop with the stand-in pair, which executes")
    if visualizer is not None:
        visualizer.StopRecording()
        visualizer.PublishRecording()
        with open(args.record, "w") as f:
            f.write(meshcat.StaticHtml())
        print(f"replay: {args.record}")
    return summary


if __name__ == "__main__":
    main()
