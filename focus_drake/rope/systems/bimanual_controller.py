"""BimanualGripperController: gripper-position actions -> joint commands of the dual-arm robot.

Both tools move along straight lines at a fixed speed to their targets while their
orientations stay fixed, by Drake's ``DifferentialInverseKinematicsSystem`` tracking the two
tool frames at once (one QP per step over all 16 joints: a least-squares cost on the stacked
6-D errors of both tools, joint centering in the null space, joint velocity limits attenuated
near the position limits). A supervisor leaf system integrates the QP's velocity into a joint
position command, watches for lines the robot cannot follow and reports why it stopped.

Why the recipe system rather than ``DoDifferentialInverseKinematics`` with a hand-stacked
Jacobian: it takes several goal frames natively, its JointVelocityLimitConstraint already
handles position limits by attenuating velocities, and it keeps the QP in C++ (one solve per
step, no Python Jacobian assembly).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import os
import sys

import numpy as np
from pydrake.common import Parallelism
from pydrake.common.value import AbstractValue, Value
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import DifferentialInverseKinematicsSystem
from pydrake.multibody.math import SpatialVelocity
from pydrake.planning import (
    DofMask,
    JointLimits,
    RobotDiagramBuilder,
    SceneGraphCollisionChecker,
)
from pydrake.systems.framework import BusValue, Diagram, DiagramBuilder, LeafSystem

from focus_drake.rope.robot import (
    JOINT_NAMES,
    NUM_JOINTS,
    Q_NOMINAL,
    TOOL_FRAMES,
    add_robot,
    check_robot_ordering,
)

# Status words (the part of ``status`` before any ':'); action_done is 1 for all but MOVING.
from focus_drake.rope.systems.controller_status import (
    IDLE,
    JOINT_LIMIT,
    MOVING,
    OVER_STRETCHED,
    REACHED,
    UNREACHABLE,
)


_LIBC = ctypes.CDLL(None)
_DEVNULL_FD = None


@contextlib.contextmanager
def _silenced_c_stdout():
    """Drops what C code prints to stdout meanwhile.

    OSQP, which Drake picks for the diff-IK QP, prints "Polishing not needed ..." on every
    solve whose constraints are all inactive, whatever its verbosity setting; 100 lines per
    simulated second would drown every log. Flushing libc's buffer before restoring fd 1
    makes sure buffered text is dropped too, not written later.
    """
    global _DEVNULL_FD
    if _DEVNULL_FD is None:
        _DEVNULL_FD = os.open(os.devnull, os.O_WRONLY)
    try:
        sys.stdout.flush()
    except (AttributeError, ValueError):
        pass
    saved = os.dup(1)
    os.dup2(_DEVNULL_FD, 1)
    try:
        yield
    finally:
        _LIBC.fflush(None)
        os.dup2(saved, 1)
        os.close(saved)


class _MotionSupervisor(LeafSystem):
    """Plans the straight tool lines, integrates diff-IK velocities, detects stops.

    Input ports:
      action (6): target positions of the left and right tool [m, world].
      robot_state (32): measured q (16, rad) and v (16, rad/s) of the robot joints.
      commanded_velocity (16): the diff-IK QP's joint velocity [rad/s].
    Output ports (all but tracking_error depend on state only, breaking the loop with diff IK):
      position (16): integrated joint position command [rad] (fed to diff IK).
      desired_poses (BusValue of RigidTransform): next waypoint pose of each tool frame.
      nominal_posture (16): posture for the joint-centering cost [rad].
      desired_state (32): joint position [rad] and velocity [rad/s] commands.
      action_done (1): 1 when the motion finished or stopped, else 0.
      tracking_error (2): distance of each measured tool position to its action target [m].
      status (str): one of the status words, with a reason after ':' when stopped.
    """

    def __init__(self, plant, robot, diff_ik_frames, *, time_step, speed, lag_tolerance,
                 rotation_tolerance, max_tool_distance, nominal_posture, held_rotations,
                 limit_margin):
        super().__init__()
        self._pose_value = Value[RigidTransform]
        self._held_key = None  # the held rotations the cached RotationMatrix objects are for
        self._held_matrices = None
        self._plant = plant
        self._context = plant.CreateDefaultContext()
        self._frames = [plant.GetFrameByName(f, robot) for f in TOOL_FRAMES]
        self._bus_names = diff_ik_frames
        self._dt = time_step
        self._speed = speed
        self._lag_tolerance = lag_tolerance
        self._rotation_tolerance = rotation_tolerance
        self._max_tool_distance = max_tool_distance
        self._nominal = np.asarray(nominal_posture, dtype=float)
        self._held_override = held_rotations
        self._limit_margin = limit_margin
        self._lower = plant.GetPositionLowerLimits()
        self._upper = plant.GetPositionUpperLimits()

        self._action = self.DeclareVectorInputPort("action", 6)
        self._robot_state = self.DeclareVectorInputPort("robot_state", 2 * NUM_JOINTS)
        self._velocity = self.DeclareVectorInputPort("commanded_velocity", NUM_JOINTS)
        # Discrete state layout: q_cmd (16), v_cmd (16), start (6), target (6), progress (2),
        # held rotations (18, row-major), mode flag (1: 1 = moving), steps spent at the target.
        self._q = slice(0, 16)
        self._v = slice(16, 32)
        self._start = slice(32, 38)
        self._target = slice(38, 44)
        self._progress = slice(44, 46)
        self._held = slice(46, 64)
        self._moving = 64
        self._settle = 65
        self._state = self.DeclareDiscreteState(66)
        self._status = self.DeclareAbstractState(Value(IDLE))
        state_only = {self.all_state_ticket()}
        self.DeclareVectorOutputPort("position", NUM_JOINTS, self._calc_position,
                                     prerequisites_of_calc=state_only)
        self.DeclareAbstractOutputPort(
            "desired_poses", lambda: AbstractValue.Make(BusValue()),
            self._calc_poses,
            prerequisites_of_calc=state_only)
        self.DeclareVectorOutputPort("nominal_posture", NUM_JOINTS, self._calc_nominal,
                                     prerequisites_of_calc={self.nothing_ticket()})
        self.DeclareVectorOutputPort(
            "desired_state", 2 * NUM_JOINTS,
            self._calc_desired_state,
            prerequisites_of_calc=state_only)
        self.DeclareVectorOutputPort("action_done", 1, self._calc_done,
                                     prerequisites_of_calc=state_only)
        self.DeclareVectorOutputPort(
            "tracking_error", 2, self._calc_tracking_error,
            prerequisites_of_calc={self.all_state_ticket(),
                                   self._robot_state.ticket()},
        )
        self.DeclareAbstractOutputPort("status", lambda: AbstractValue.Make(""),
                                       self._calc_status, prerequisites_of_calc=state_only)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            time_step, 0.0, self._update)

    # ------------------------------------------------------------------ kinematics
    def _tool_poses(self, q):
        self._plant.SetPositions(self._context, q)
        return [f.CalcPoseInWorld(self._context) for f in self._frames]

    # ------------------------------------------------------------------ events
    def _initialize(self, context, state):
        x = self._robot_state.Eval(context)
        if not np.all(np.isfinite(x)):
            raise RuntimeError("BimanualGripperController: robot_state input is not finite")
        self._fill_state(state, x[:NUM_JOINTS], None)

    def reset_state(self, context, q, held_rotations=None):
        """Sets the state in this system's ``context`` as if initialised at ``q``."""
        if q.shape != (NUM_JOINTS,) or not np.all(np.isfinite(q)):
            raise ValueError(f"reset: q must be {NUM_JOINTS} finite joint angles, got {q}")
        self._fill_state(context.get_mutable_state(), q, held_rotations)

    def _fill_state(self, state, q, held_rotations):
        q = np.clip(q, self._lower, self._upper)
        poses = self._tool_poses(q)
        xd = np.zeros(66)
        xd[self._q] = q
        positions = np.concatenate([p.translation() for p in poses])
        xd[self._start] = positions
        xd[self._target] = positions
        held_rotations = self._held_override if held_rotations is None else held_rotations
        if held_rotations is None:
            held = np.stack([p.rotation().matrix() for p in poses])
        else:
            held = np.asarray(held_rotations, dtype=float).reshape(2, 3, 3)
        xd[self._held] = held.reshape(-1)
        state.get_mutable_discrete_state().set_value(xd)
        state.get_mutable_abstract_state(int(self._status)).set_value(IDLE)

    def _update(self, context, state):
        """One control step: take a new action (a straight line per tool from where the
        commanded tools are now), advance both waypoints along their lines, and stop, saying
        why, when the robot cannot follow. The line geometry and the waypoints are computed
        once per step (docs/speed.md: the version before computed them three to four times;
        the transitions are the same bit for bit, tests/rope/test_target_scene_speed.py)."""
        xd = context.get_discrete_state(self._state).get_value().copy()
        status = context.get_abstract_state(int(self._status)).get_value()
        target = xd[self._target]
        # An unconnected action means "hold the current target".
        action = (np.asarray(self._action.Eval(context), dtype=float)
                  if self._action.HasValue(context) else target.copy())
        if not np.isfinite(action).all():
            self._write(state, xd, moving=False, status=f"{UNREACHABLE}: action is not finite")
            return
        q = xd[self._q]
        if np.abs(action - target).max() > 1e-9:
            poses = self._tool_poses(q)
            xd[self._start] = np.concatenate([p.translation() for p in poses])
            xd[self._target] = action
            xd[self._progress] = 0.0
            xd[self._settle] = 0.0
            xd[self._moving] = 1.0
            status = MOVING
        if xd[self._moving] < 0.5:
            xd[self._v] = 0.0
            self._write(state, xd, moving=False, status=status)
            return

        # The QP's answer for the waypoint currently on desired_poses.
        with _silenced_c_stdout():
            v = np.asarray(self._velocity.Eval(context), dtype=float)
        if not np.isfinite(v).all():
            v = np.zeros(NUM_JOINTS)
        q_next = np.minimum(np.maximum(q + v * self._dt, self._lower), self._upper)
        start = xd[self._start].reshape(2, 3)
        delta = xd[self._target].reshape(2, 3) - start
        lengths = np.sqrt((delta * delta).sum(axis=1))
        progress = xd[self._progress]
        aimed = self._waypoints_on(start, delta, lengths, progress)
        poses = self._tool_poses(q_next)
        held = xd[self._held].reshape(2, 3, 3)
        lag, tilt = [], []
        for i, p in enumerate(poses):
            lag.append(float(np.sqrt(np.sum((p.translation() - aimed[i]) ** 2))))
            c = 0.5 * (np.sum(held[i] * p.rotation().matrix()) - 1.0)
            tilt.append(float(np.arccos(min(max(c, -1.0), 1.0))))
        if max(lag) > self._lag_tolerance or max(tilt) > self._rotation_tolerance:
            # The robot cannot follow the line: keep the last command that did, say why.
            xd[self._v] = 0.0
            self._write(state, xd, moving=False, status=self._stop_reason(q, lag, tilt))
            return
        xd[self._q] = q_next
        xd[self._v] = v

        step = self._speed * self._dt
        done = progress >= lengths
        advanced = np.minimum(progress + step, lengths)
        if done[0] and done[1]:
            # Both lines done: a few more QP steps at the target shave off the last residual.
            xd[self._settle] += 1
            if max(lag) < 0.1 * self._lag_tolerance or xd[self._settle] >= 10:
                xd[self._v] = 0.0
                self._write(state, xd, moving=False, status=REACHED)
                return
        if self._max_tool_distance is not None:
            left, right = self._waypoints_on(start, delta, lengths, advanced)
            gap = left - right
            distance = math.sqrt(gap.dot(gap))  # np.linalg.norm of a vector
            # Only a step that stretches further is refused: tools that start too far apart
            # may still move closer together.
            if distance > self._max_tool_distance:
                gap_now = aimed[0] - aimed[1]
                if distance > math.sqrt(gap_now.dot(gap_now)):
                    xd[self._v] = 0.0
                    self._write(
                        state, xd, moving=False,
                        status=f"{OVER_STRETCHED}: tools would be {distance:.3f} m apart "
                        f"(max_tool_distance {self._max_tool_distance:.3f} m)",
                    )
                    return
        xd[self._progress] = advanced
        self._write(state, xd, moving=True, status=MOVING)

    @staticmethod
    def _waypoints_on(start, delta, lengths, progress):
        """:meth:`_waypoints` from the lines' precomputed start, delta and lengths."""
        fraction = np.minimum(progress, lengths) / np.maximum(lengths, 1e-12)
        return start + fraction[:, None] * delta

    def _stop_reason(self, q, lag, tilt):
        side = int(np.argmax(np.array(lag) / self._lag_tolerance
                             + np.array(tilt) / self._rotation_tolerance))
        detail = (f"{TOOL_FRAMES[side]} off its line by {lag[side] * 1000:.1f} mm and "
                  f"{np.degrees(tilt[side]):.2f} deg")
        near = [JOINT_NAMES[i] for i in range(NUM_JOINTS)
                if min(q[i] - self._lower[i], self._upper[i] - q[i]) < self._limit_margin]
        if near:
            return f"{JOINT_LIMIT}: {', '.join(near)} at a position limit; {detail}"
        return f"{UNREACHABLE}: {detail}"

    def _write(self, state, xd, *, moving, status):
        xd[self._moving] = 1.0 if moving else 0.0
        state.get_mutable_discrete_state().set_value(xd)
        state.get_mutable_abstract_state(int(self._status)).set_value(status)

    # ------------------------------------------------------------------ lines
    def _waypoints(self, xd):
        # Plain arithmetic, no np.linalg dispatch (the same as _update's, one formula).
        start = xd[self._start].reshape(2, 3)
        delta = xd[self._target].reshape(2, 3) - start
        lengths = np.sqrt((delta * delta).sum(axis=1))
        return self._waypoints_on(start, delta, lengths, xd[self._progress])

    # ------------------------------------------------------------------ outputs
    def _calc_position(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[self._q])

    def _calc_poses(self, context, output):
        # The RotationMatrix objects of the held orientations are cached: they change only at
        # initialisation and reset.
        xd = context.get_discrete_state(self._state).get_value()
        key = xd[self._held].tobytes()
        if key != self._held_key:
            held = xd[self._held].reshape(2, 3, 3)
            self._held_matrices = [RotationMatrix(R) for R in held]
            self._held_key = key
        if xd[self._moving] > 0.5:
            points = self._waypoints(xd)
        else:
            points = [p.translation() for p in self._tool_poses(xd[self._q])]
        bus = BusValue()
        for name, R, p in zip(self._bus_names, self._held_matrices, points):
            bus.Set(name, self._pose_value(RigidTransform(R, p)))
        output.set_value(bus)

    def _calc_desired_state(self, context, output):
        # q and v are adjacent in the state: one slice, no concatenate.
        output.SetFromVector(
            context.get_discrete_state(self._state).get_value()[self._q.start:self._v.stop])

    def _calc_nominal(self, context, output):
        output.SetFromVector(self._nominal)

    def _calc_done(self, context, output):
        xd = context.get_discrete_state(self._state).get_value()
        output.SetFromVector([0.0 if xd[self._moving] > 0.5 else 1.0])

    def _calc_tracking_error(self, context, output):
        xd = context.get_discrete_state(self._state).get_value()
        q = np.asarray(self._robot_state.Eval(context), dtype=float)[:NUM_JOINTS]
        poses = self._tool_poses(q)
        target = xd[self._target].reshape(2, 3)
        output.SetFromVector([np.linalg.norm(p.translation() - t) for p, t in zip(poses, target)])

    def _calc_status(self, context, output):
        output.set_value(context.get_abstract_state(int(self._status)).get_value())


def make_controller_plant():
    """A robot-only RobotDiagram (for the controller's kinematics and collision checker)."""
    # Like focus_drake.paths.make_parser: constructing a Parser (here inside the
    # RobotDiagramBuilder) fails under DRAKE_ALLOW_NETWORK without 'package_map' because of
    # Drake's remote drake_models entry, although nothing is downloaded. Allow it only while
    # constructing.
    key = "DRAKE_ALLOW_NETWORK"
    saved = os.environ.get(key)
    if saved and "package_map" not in saved.split(":"):
        os.environ[key] = saved + ":package_map"
    try:
        builder = RobotDiagramBuilder(time_step=0.0)
    finally:
        if saved is not None:
            os.environ[key] = saved
    robot = add_robot(builder.plant(), builder.parser(), gravity_compensated=True, set_gains=False)
    builder.plant().Finalize()
    return builder.Build(), robot


# Set by the command line (focus_drake.cli) for itself and the processes it starts (workers
# inherit the environment): Drake's INFO lines are then kept off the console.
QUIET_DRAKE_INFO_ENV = "FOCUS_DRAKE_QUIET_DRAKE_INFO"


@contextlib.contextmanager
def _quiet_drake_info():
    """Under the command line (and its workers: :data:`QUIET_DRAKE_INFO_ENV`), Drake's logger at
    WARNING for the block (then as it was): the collision checker's constructor logs
    ``Allocating contexts to support implicit context parallelism 1`` at INFO, on every target
    station a worker or a command builds. A library user's process keeps Drake's logging as
    Drake (or the user) set it: the line is theirs to filter."""
    logger = logging.getLogger("drake")
    previous = logger.level
    if os.environ.get(QUIET_DRAKE_INFO_ENV) == "1" and logger.getEffectiveLevel() < logging.WARNING:
        logger.setLevel(logging.WARNING)  # pydrake passes the level on to Drake's C++ logger
    try:
        yield
    finally:
        logger.setLevel(previous)


class BimanualGripperController(Diagram):
    """Moves both tools of the dual-arm robot to target positions, orientations held.

    ``BimanualGripperController(plant=None, robot=None, *, time_step=None, speed=0.1, ...)``
    is a Diagram (diff IK + supervisor) to add to a builder. ``plant``/``robot`` (optional) are
    the simulation plant and its robot instance: their joint order is checked and the plant's
    discrete time step is the default control period. The controller keeps its own robot-only
    plant for kinematics, so the simulated plant may hold anything else (the rope).

    .. pydrake_system::

        name: BimanualGripperController
        input_ports:
        - action
        - robot_state
        output_ports:
        - desired_state
        - action_done
        - tracking_error
        - status

    Input ports:
      action (6): target positions [m, world] of the left tool then the right tool. Optional:
        while it is unconnected the tools hold their current targets.
      robot_state (32): q [rad] and v [rad/s] of the 16 robot joints in JOINT_NAMES order
        (the plant's ``get_state_output_port(robot)``).
    Output ports:
      desired_state (32): joint position [rad] and velocity [rad/s] commands, for the plant's
        ``get_desired_state_input_port(robot)`` (PD-tracked by the actuators' gains).
      action_done (1): 1 once both tools reached their targets or the motion stopped, else 0.
      tracking_error (2): distance [m] of each measured tool position to its action target.
      status (str, abstract): ``idle``, ``moving``, ``reached``, or a stop reason
        ``unreachable: ...``, ``joint_limit: ...``, ``over-stretched: ...``.

    Parameters: ``time_step`` [s] of the control loop (default: the plant's, else 0.01);
    ``speed`` [m/s] of each tool along its line; ``lag_tolerance`` [m] and
    ``rotation_tolerance`` [rad]: how far the commanded tools may leave their lines / held
    orientations before the motion is stopped as unreachable (or joint_limit, when a joint is
    within 0.02 rad of a limit); ``max_tool_distance`` [m] (optional): stop as over-stretched
    if the tools would get further apart; ``nominal_posture`` (16) for joint centering
    (default ``q_initial``, else Q_NOMINAL); ``held_rotations`` (2,3,3) of the tools in world
    (default: those at initialisation / ``reset``). ``q_initial`` is accepted for the joint
    centering default; the commanded motion always starts from the measured configuration at
    initialisation (or from ``reset``).
    """

    def __init__(self, plant=None, robot=None, *, time_step: float | None = None,
                 speed: float = 0.1, lag_tolerance: float = 0.002,
                 rotation_tolerance: float = np.radians(1.0),
                 max_tool_distance: float | None = None, nominal_posture=None,
                 q_initial=None, held_rotations=None, posture_gain: float = 1.0,
                 cartesian_qp_weight: float = 100.0):
        """The controller of ``robot`` in ``plant`` (both optional: the shipped robot model);
        the parameters are listed in the class docstring."""
        super().__init__()
        if plant is not None and robot is not None:
            check_robot_ordering(plant, robot)
        if time_step is None:
            plant_step = plant.time_step() if plant is not None else 0.0
            time_step = plant_step if plant_step > 0 else 0.01
        if time_step <= 0 or speed <= 0:
            raise ValueError(f"time_step ({time_step}) and speed ({speed}) must be positive")
        if max_tool_distance is not None and max_tool_distance <= 0:
            raise ValueError(f"max_tool_distance must be positive, got {max_tool_distance}")
        robot_diagram, own_robot = make_controller_plant()
        own_plant = robot_diagram.plant()
        self._robot_diagram = robot_diagram  # keeps the checker's model alive
        frame_names = [own_plant.GetFrameByName(f, own_robot).scoped_name().to_string()
                       for f in TOOL_FRAMES]
        with _quiet_drake_info():
            checker = SceneGraphCollisionChecker(
                model=robot_diagram, robot_model_instances=[own_robot], edge_step_size=0.05,
                env_collision_padding=0.0, self_collision_padding=0.0,
                implicit_context_parallelism=Parallelism(1),
            )
        S = DifferentialInverseKinematicsSystem
        recipe = S.Recipe()
        recipe.AddIngredient(S.LeastSquaresCost(S.LeastSquaresCost.Config(
            cartesian_qp_weight=cartesian_qp_weight)))
        recipe.AddIngredient(S.JointCenteringCost(S.JointCenteringCost.Config(
            posture_gain=posture_gain)))
        active = DofMask(own_plant.num_positions(), True)
        recipe.AddIngredient(S.JointVelocityLimitConstraint(
            S.JointVelocityLimitConstraint.Config(), JointLimits(own_plant, active)))
        # The clamp only guards against a wild request; the lines ask for `speed` m/s.
        limit = SpatialVelocity(w=np.full(3, 2.0), v=np.full(3, 1.0))
        diff_ik = S(recipe=recipe,
                    task_frame=own_plant.world_frame().scoped_name().to_string(),
                    collision_checker=checker, active_dof=active, time_step=time_step,
                    K_VX=1.0, Vd_TG_limit=limit)
        if nominal_posture is None:
            nominal_posture = Q_NOMINAL if q_initial is None or len(q_initial) == 0 else q_initial
        nominal = np.asarray(nominal_posture, dtype=float)
        if nominal.shape != (NUM_JOINTS,):
            raise ValueError(f"nominal_posture must have {NUM_JOINTS} entries, got {nominal.shape}")
        supervisor = _MotionSupervisor(
            own_plant, own_robot, frame_names, time_step=time_step, speed=speed,
            lag_tolerance=lag_tolerance, rotation_tolerance=rotation_tolerance,
            max_tool_distance=max_tool_distance, nominal_posture=nominal,
            held_rotations=held_rotations, limit_margin=0.02,
        )
        builder = DiagramBuilder()
        builder.AddNamedSystem("diff_ik", diff_ik)
        builder.AddNamedSystem("supervisor", supervisor)
        builder.Connect(supervisor.GetOutputPort("position"), diff_ik.get_input_port_position())
        builder.Connect(supervisor.GetOutputPort("nominal_posture"),
                        diff_ik.get_input_port_nominal_posture())
        builder.Connect(supervisor.GetOutputPort("desired_poses"),
                        diff_ik.get_input_port_desired_cartesian_poses())
        builder.Connect(diff_ik.get_output_port_commanded_velocity(),
                        supervisor.GetInputPort("commanded_velocity"))
        builder.ExportInput(supervisor.GetInputPort("action"), "action")
        builder.ExportInput(supervisor.GetInputPort("robot_state"), "robot_state")
        for name in ("desired_state", "action_done", "tracking_error", "status"):
            builder.ExportOutput(supervisor.GetOutputPort(name), name)
        builder.BuildInto(self)
        self.set_name("bimanual_gripper_controller")
        self.supervisor = supervisor
        self.diff_ik = diff_ik
        self.time_step = time_step

    def reset(self, context, q, held_rotations=None) -> None:
        """Makes ``q`` (16, rad) the commanded configuration, idle, in this controller's
        ``context`` (from ``GetMyMutableContextFromRoot``). Call after moving the plant's robot
        to ``q`` between episodes; the held orientations become those at ``q`` unless given."""
        sub = self.GetMutableSubsystemContext(self.supervisor, context)
        self.supervisor.reset_state(sub, np.asarray(q, dtype=float), held_rotations)


def add_bimanual_gripper_controller(builder, plant, robot, **kwargs):
    """Adds a BimanualGripperController to ``builder`` wired to ``plant``'s robot instance
    (robot_state in, desired_state out); returns it. Its ``action`` input is left to the caller."""
    controller = builder.AddSystem(BimanualGripperController(plant, robot, **kwargs))
    builder.Connect(plant.get_state_output_port(robot), controller.GetInputPort("robot_state"))
    builder.Connect(controller.GetOutputPort("desired_state"),
                    plant.get_desired_state_input_port(robot))
    return controller


__all__ = [
    "BimanualGripperController",
    "add_bimanual_gripper_controller",
    "make_controller_plant",
    "IDLE", "MOVING", "REACHED", "UNREACHABLE", "JOINT_LIMIT", "OVER_STRETCHED",
]
