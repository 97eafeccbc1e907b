"""The BimanualGripperController on your own robot-only plant.

    DRAKE_ALLOW_NETWORK=meshcat python examples/bimanual_controller.py

Builds a MultibodyPlant with just the dual-arm robot (``models/robot/dual_arm.urdf``, no rope,
no engine bay), adds the controller (differential IK for both tools at once, straight tool
paths at 0.1 m/s, tool orientations held), sends one action (both tools 8 cm forward and 5 cm
down) from a ConstantVectorSource and simulates until the controller reports ``reached``.
"""

import argparse

import numpy as np
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from focus_drake.paths import make_parser
from focus_drake.rope.robot import NOMINAL_TOOL_POSITIONS, Q_NOMINAL, TOOL_FRAMES, add_robot
from focus_drake.rope.systems.bimanual_controller import BimanualGripperController


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--offset", type=float, nargs=3, default=[0.08, 0.0, -0.05],
                        metavar=("DX", "DY", "DZ"), help="tool displacement, m (both tools)")
    parser.add_argument("--max-time", type=float, default=3.0, help="simulated seconds at most")
    args = parser.parse_args(argv)

    builder = DiagramBuilder()
    plant, _scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.01), builder)
    # make_parser: a Parser with the focus_drake package registered (package://focus_drake/...).
    robot = add_robot(plant, make_parser(plant))
    plant.Finalize()
    plant.SetDefaultPositions(robot, Q_NOMINAL)  # the default context starts at the nominal pose

    controller = builder.AddNamedSystem("controller", BimanualGripperController(plant, robot))
    builder.Connect(plant.get_state_output_port(robot), controller.GetInputPort("robot_state"))
    builder.Connect(controller.GetOutputPort("desired_state"),
                    plant.get_desired_state_input_port(robot))
    start = np.concatenate([NOMINAL_TOOL_POSITIONS["left"], NOMINAL_TOOL_POSITIONS["right"]])
    target = start + np.tile(args.offset, 2)
    builder.Connect(builder.AddNamedSystem("target", ConstantVectorSource(target)).get_output_port(),
                    controller.GetInputPort("action"))
    diagram = builder.Build()

    simulator = Simulator(diagram)
    context = simulator.get_context()
    controller_context = controller.GetMyContextFromRoot(context)
    status = ""
    while context.get_time() < args.max_time:
        simulator.AdvanceTo(context.get_time() + 0.1)
        status = controller.GetOutputPort("status").Eval(controller_context)
        if status not in ("idle", "moving"):
            break
    plant_context = plant.GetMyContextFromRoot(context)
    tools = np.concatenate([plant.GetFrameByName(f, robot).CalcPoseInWorld(plant_context).translation()
                            for f in TOOL_FRAMES])
    error = controller.GetOutputPort("tracking_error").Eval(controller_context)
    summary = {"status": status, "time": context.get_time(), "tools": tools, "target": target,
               "tracking_error": np.asarray(error).copy()}
    print(f"status '{status}' at t = {summary['time']:.2f} s; tool errors "
          f"{np.round(1000 * summary['tracking_error'], 2).tolist()} mm")
    return summary


if __name__ == "__main__":
    main()
