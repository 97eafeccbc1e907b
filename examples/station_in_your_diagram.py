"""A rope station in your own diagram: your own action source, a VectorLogSink and Meshcat.

    DRAKE_ALLOW_NETWORK=meshcat python examples/station_in_your_diagram.py --record station.html

The station (``MakeRopeStation``) is an ordinary Drake Diagram: add it to a builder, wire its
``action`` input to anything that outputs 6 numbers (here a trajectory of gripper targets:
hold still for a second while the rope settles, move both grippers 10 cm forward and 10 cm up,
come back), log its outputs and show it in Meshcat. Prints where the rope's middle was and
writes a self-contained HTML replay with ``--record``.
"""

import argparse

import numpy as np
from pydrake.geometry import Meshcat, MeshcatParams, MeshcatVisualizer
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from focus_drake.rope.station import MakeRopeStation
from focus_drake.viz import frame_scene


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--scenario", default="source_rope", help="rope scenario (name or YAML)")
    parser.add_argument("--duration", type=float, default=6.0, help="simulated seconds")
    parser.add_argument("--record", default=None, metavar="HTML", help="write a Meshcat replay")
    parser.add_argument("--no-meshcat", action="store_true", help="no visualizer at all")
    args = parser.parse_args(argv)

    builder = DiagramBuilder()
    station = builder.AddSystem(MakeRopeStation(args.scenario, name="station"))
    s = station.scenario
    start = np.concatenate([s.grippers.left_initial, s.grippers.right_initial])
    shift = np.tile([0.10, 0.0, 0.10], 2)
    # Your own action source: gripper targets over time (first-order hold between knots).
    t_move = max(1.0, 0.3 * args.duration)
    knots = np.array([0.0, 1.0, 1.0 + t_move, 1.0 + 2 * t_move])
    targets = np.column_stack([start, start, start + shift, start])
    actions = builder.AddNamedSystem(
        "my_actions", TrajectorySource(PiecewisePolynomial.FirstOrderHold(knots, targets)))
    builder.Connect(actions.get_output_port(), station.GetInputPort("action"))

    rope_log = LogVectorOutput(station.GetOutputPort("rope_state"), builder, publish_period=0.05)
    grippers_log = LogVectorOutput(station.GetOutputPort("gripper_positions"), builder,
                                   publish_period=0.05)
    meshcat = visualizer = None
    if not args.no_meshcat:
        # Served on this machine only (open meshcat.web_url() in a browser).
        meshcat = Meshcat(MeshcatParams(host="127.0.0.1"))
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, station.GetOutputPort("query_object"), meshcat)
        hanging = station.GetOutputPort("rope_state").Eval(station.CreateDefaultContext())
        frame_scene(meshcat, s, np.vstack([hanging.reshape(-1, 3), targets.T.reshape(-1, 3)]))
        print(f"Meshcat: {meshcat.web_url()}")

    diagram = builder.Build()
    simulator = Simulator(diagram)
    if visualizer is not None and args.record:
        visualizer.StartRecording(False)
    simulator.AdvanceTo(args.duration)

    root = simulator.get_context()
    rope = rope_log.FindLog(root).data().T.reshape(-1, s.rope.num_points, 3)
    grippers = grippers_log.FindLog(root).data().T
    middle = rope[:, s.rope.num_points // 2]
    summary = {
        "samples": len(rope),
        "lowest_middle_z": float(middle[:, 2].min()),
        "highest_middle_z": float(middle[:, 2].max()),
        "max_gripper_travel": float(np.abs(grippers - start).max()),
        "final_grippers": grippers[-1],
    }
    print(f"{summary['samples']} samples; rope middle z from {summary['lowest_middle_z']:.3f} "
          f"to {summary['highest_middle_z']:.3f} m; grippers moved up to "
          f"{summary['max_gripper_travel']:.3f} m")
    if meshcat is not None:
        # The camera on what moved: the rope and the grippers over the run (from the scene's
        # side, at a distance that fits them in Meshcat's default view).
        frame_scene(meshcat, s, np.vstack([rope.reshape(-1, 3), grippers.reshape(-1, 3)]))
    if visualizer is not None and args.record:
        visualizer.StopRecording()
        visualizer.PublishRecording()
        with open(args.record, "w") as f:
            f.write(meshcat.StaticHtml())
        print(f"replay: {args.record}")
        summary["replay"] = args.record
    return summary


if __name__ == "__main__":
    main()
