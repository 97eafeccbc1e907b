"""RopeStateSensor and RopeContactSensor: rope points, holder positions and contact."""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.systems.framework import BasicVector, LeafSystem


class RopeStateSensor(LeafSystem):
    """Rope points and gripper (holder) positions from the plant state.

    .. pydrake_system::

        name: RopeStateSensor
        input_ports:
        - plant_state
        output_ports:
        - rope_state
        - gripper_positions

    Input ports:
        plant_state (nq + nv): the MultibodyPlant's full state [q; v] (m, rad, m/s, rad/s; the
            plant's ``state`` output).
    Output ports:
        rope_state (3 * num_points): the rope points from the first (left) end to the last
            (right) end, evenly spaced along the rope, both ends included, flattened as
            [x0, y0, z0, x1, ...], metres, world frame.
        gripper_positions (6): the world positions of the points holding the left and the
            right end (the grippers, or the robot's tool frames), metres.

    The sensor keeps a private plant context to evaluate link poses; nothing is computed until
    an output is evaluated, and both outputs share one pose evaluation.
    """

    def __init__(self, plant: MultibodyPlant, rope, left_frame, right_frame):
        """Sense ``rope`` (a :class:`~focus_drake.rope.model.Rope` of ``plant``) and the
        origins of ``left_frame`` / ``right_frame`` (its holders)."""
        super().__init__()
        self._links = list(rope.links)
        self._half = 0.5 * rope.link_length
        self._plant = plant
        self._rope = rope
        self._frames = (left_frame, right_frame)
        self._plant_context = plant.CreateDefaultContext()
        nx = plant.num_multibody_states()
        self._state_port = self.DeclareVectorInputPort("plant_state", nx)
        n = 3 * rope.num_points
        self.DeclareVectorOutputPort("rope_state", n, self._calc_rope,
                                     {self.input_port_ticket(self._state_port.get_index())})
        self.DeclareVectorOutputPort("gripper_positions", 6, self._calc_grippers,
                                     {self.input_port_ticket(self._state_port.get_index())})

    def _sync(self, context):
        x = self._state_port.Eval(context)
        # The private context only needs positions for poses.
        self._plant.SetPositionsAndVelocities(self._plant_context, x)
        return self._plant_context

    def rope_points(self, context) -> np.ndarray:
        return self._rope.points(self._plant, self._sync(context))

    def _calc_rope(self, context, output: BasicVector):
        # Rope.points_from_poses as one array expression: point i is link i's centre minus
        # half a link along its z axis, the last point the last centre plus it (the same
        # elementwise operations, so the same numbers).
        pc = self._sync(context)
        poses = [self._plant.EvalBodyPoseInWorld(pc, b) for b in self._links]
        centres = np.array([X.translation() for X in poses])
        axes = np.array([X.rotation().col(2) for X in poses])
        points = np.empty((len(poses) + 1, 3))
        points[:-1] = centres - self._half * axes
        points[-1] = centres[-1] + self._half * axes[-1]
        output.SetFromVector(points.ravel())

    def _calc_grippers(self, context, output: BasicVector):
        pc = self._sync(context)
        out = [f.CalcPoseInWorld(pc).translation() for f in self._frames]
        output.SetFromVector(np.concatenate(out))


class RopeContactSensor(LeafSystem):
    """1 where any rope link touches anything other than the bodies holding its ends, else 0.

    .. pydrake_system::

        name: RopeContactSensor
        input_ports:
        - contact_results
        output_ports:
        - rope_contact

    Input ports:
        contact_results (abstract): the plant's ContactResults.
    Output ports:
        rope_contact (1): 1.0 or 0.0 (unitless flag). Contact of the rope with itself does not count (it happens
            in free space too); contact with obstacles, the robot or the ground does.

    The rope scenes use point contact (``plant_config.contact_model: point``); hydroelastic
    contacts are not inspected.
    """

    def __init__(self, plant: MultibodyPlant, rope, holder_bodies=()):
        """Watch ``rope``'s links in ``plant``; contacts with ``holder_bodies`` do not count."""
        super().__init__()
        self._rope_bodies = {int(i) for i in rope.body_indices()}
        self._ignored = self._rope_bodies | {int(b.index()) for b in holder_bodies}
        self._port = self.DeclareAbstractInputPort("contact_results", _abstract(ContactResults()))
        self.DeclareVectorOutputPort("rope_contact", 1, self._calc)

    def in_contact(self, results: ContactResults) -> bool:
        for k in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(k)
            a, b = int(info.bodyA_index()), int(info.bodyB_index())
            if (a in self._rope_bodies and b not in self._ignored) or (
                    b in self._rope_bodies and a not in self._ignored):
                return True
        return False

    def _calc(self, context, output: BasicVector):
        output.SetAtIndex(0, float(self.in_contact(self._port.Eval(context))))


def _abstract(value):
    from pydrake.common.value import AbstractValue

    return AbstractValue.Make(value)
