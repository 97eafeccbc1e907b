"""RopeEnvironment: one gripper-position action in, one rope transition out.

Executing an action moves each gripper in a straight line to its target at the scenario's
gripper speed (0.1 m/s) and then lets the rope come to rest (:meth:`RopeEnvironment.settle`:
until the largest rope-point speed stays below ``settle_speed_threshold``, with extra joint
damping during the settle only, capped at ``settle_time_max``), so that the positions-only
state is (nearly) Markov: quasi-static transitions, see docs/physics.md. An
action that would over-stretch the rope (grippers further apart than ``max_stretch_ratio`` x
the rope length at any point of the motion), leave the workspace, or that the robot cannot
reach is refused with a reason and nothing is simulated.

The same class serves the source scene (floating grippers) and the target scene (dual-arm
robot with a differential-IK controller, engine bay); the scenario decides.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from pydrake.systems.analysis import Simulator

from focus_drake.rope.station import build_rope_diagram
from focus_drake.domains.base import get_domain
from focus_drake.env import Environment, Transition, random_action
from focus_drake.rope.scenario import Scenario, load_scenario
from focus_drake.rope.systems.controller_status import OVER_STRETCHED, STOPPED, UNREACHABLE, status_word

if TYPE_CHECKING:  # annotations only
    from pydrake.geometry import Meshcat


@dataclass(frozen=True)
class RopeTask:
    """A start configuration (gripper positions) and the goal point for the rope's middle."""

    name: str
    left_start: tuple
    right_start: tuple
    goal: tuple


class SimulationDiverged(RuntimeError):
    """The physics produced NaN or an exploding state."""


def max_gripper_distance_along_motion(start_left, start_right, target_left, target_right, speed=1.0):
    """Largest left-right distance while both grippers move straight at the same speed, each
    stopping at its target (the distance is convex on each linear piece, so the ends and the
    moment the first gripper stops are enough)."""
    dl = np.asarray(target_left) - start_left
    dr = np.asarray(target_right) - start_right
    tl, tr = np.linalg.norm(dl) / speed, np.linalg.norm(dr) / speed
    t_kink = min(tl, tr)

    def at(t):
        pl = start_left + (dl * min(t / tl, 1.0) if tl > 0 else 0.0)
        pr = start_right + (dr * min(t / tr, 1.0) if tr > 0 else 0.0)
        return np.linalg.norm(pl - pr)

    return max(at(0.0), at(t_kink), at(max(tl, tr)))


class RopeEnvironment(Environment):
    """A rope scene from a scenario file or object. See the module docstring.

    Attributes:
        station: the built :class:`focus_drake.rope.station.RopeStation`.
        simulator: the Drake Simulator (its context is the environment's state).
    """

    settles = True  # step() ends with the quasi-static settle (settle_seconds, settle_capped)

    @classmethod
    def domain_for(cls, scenario):
        # The state layout follows the scenario's rope (rope.num_points points).
        return get_domain(scenario.domain, num_points=scenario.rope.num_points)

    def __init__(self, scenario: Scenario | str | os.PathLike, meshcat: Meshcat | None = None):
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.domain = self.domain_for(self.scenario)
        self.station = build_rope_diagram(self.scenario, meshcat)
        self.diagram = self.station.diagram
        self.simulator = Simulator(self.diagram)
        self.simulator.set_target_realtime_rate(0.0)
        self.context = self.simulator.get_mutable_context()
        self._action_port = self.diagram.GetInputPort("action")
        self._rope_port = self.diagram.GetOutputPort("rope_state")
        self._grippers_port = self.diagram.GetOutputPort("gripper_positions")
        self._contact_port = self.diagram.GetOutputPort("rope_contact")
        self._done_port = self.diagram.GetOutputPort("action_done")
        # Inverse-kinematics reachability of gripper targets (the robot only).
        self._reachable = self.station.reachable if self.station.has_robot else None
        self.reset()

    # --- state --------------------------------------------------------------------------
    def observe(self) -> np.ndarray:
        return np.concatenate([self._rope_port.Eval(self.context), self._grippers_port.Eval(self.context)])

    def rope_point_speeds(self) -> np.ndarray:
        """(num_points,) instantaneous speed of each rope point, m/s (from the links' spatial
        velocities: a point's velocity is the link's v + w x r)."""
        plant = self.station.plant
        pc = plant.GetMyContextFromRoot(self.context)
        rope = self.station.rope
        half = 0.5 * rope.link_length
        out = np.empty(rope.num_points)
        for i, body in enumerate(rope.links):
            V = plant.EvalBodySpatialVelocityInWorld(pc, body)
            z = plant.EvalBodyPoseInWorld(pc, body).rotation().matrix()[:, 2]
            v, w = V.translational(), V.rotational()
            out[i] = np.linalg.norm(v - half * np.cross(w, z))
            if i == len(rope.links) - 1:
                out[i + 1] = np.linalg.norm(v + half * np.cross(w, z))
        return out

    @property
    def gripper_positions(self) -> np.ndarray:
        return np.asarray(self._grippers_port.Eval(self.context)).copy()

    def reset(self, left=None, right=None, settle_time: float | None = None) -> np.ndarray:
        """Grippers at ``left``/``right`` (default: the scenario's initial positions), the
        rope on a sagging arc between them, then the scenario's settle (:meth:`settle`, capped
        at 2 x ``settle_time_max``; with ``settle_speed_threshold`` 0: 2 x ``settle_time``), or
        exactly ``settle_time`` seconds of plain simulation if given. Returns the state."""
        s = self.scenario
        left = np.asarray(s.grippers.left_initial if left is None else left, float)
        right = np.asarray(s.grippers.right_initial if right is None else right, float)
        self.context.SetTime(0.0)
        self.diagram.SetDefaultContext(self.context)
        # Holders there (the target scene places its robot by IK), the rope on a sagging arc.
        self.station.SetRopeHolders(self.context, left, right)
        actual = self.gripper_positions
        self._action_port.FixValue(self.context, actual)
        self.simulator.Initialize()
        if settle_time is None and s.settle_speed_threshold > 0:
            self.settle(cap=2 * s.settle_time_max)
        else:
            self._advance(2 * s.settle_time if settle_time is None else settle_time)
        return self.observe()

    # --- actions ------------------------------------------------------------------------
    def check_action(self, action) -> tuple[bool, str]:
        a = np.asarray(action, dtype=float).ravel()
        if a.shape != (6,):
            return False, f"action must have 6 numbers (left xyz, right xyz), got {a.shape}"
        if not np.all(np.isfinite(a)):
            return False, "action is not finite"
        lo, hi = np.asarray(self.scenario.workspace.lower), np.asarray(self.scenario.workspace.upper)
        for name, p in (("left", a[:3]), ("right", a[3:])):
            if np.any(p < lo) or np.any(p > hi):
                return False, f"{name} gripper target {np.round(p, 3).tolist()} leaves the workspace"
        gap = float(np.linalg.norm(a[:3] - a[3:]))
        if gap < 2 * self.scenario.grippers.radius:
            return False, (f"grippers would be {gap:.3f} m apart, closer than their diameter "
                           f"{2 * self.scenario.grippers.radius:.3f} m")
        g = self.gripper_positions
        limit = self.scenario.max_stretch_ratio * self.scenario.rope.length
        d = max_gripper_distance_along_motion(g[:3], g[3:], a[:3], a[3:])
        if d > limit:
            return False, f"{OVER_STRETCHED}: grippers would be {d:.3f} m apart (limit {limit:.3f} m)"
        if self._reachable is not None and not bool(self._reachable(a[None, :3], a[None, 3:])[0]):
            return False, f"{UNREACHABLE}: the robot cannot reach these gripper positions"
        return True, ""

    def step(self, action) -> Transition:
        a = np.asarray(action, dtype=float).ravel()
        state = self.observe()
        ok, reason = self.check_action(a)
        if not ok:
            return Transition(state, a, state.copy(), False, False, reason)
        g = self.gripper_positions
        move_time = max(np.linalg.norm(a[:3] - g[:3]), np.linalg.norm(a[3:] - g[3:])) / self._speed()
        self._action_port.FixValue(self.context, a)
        dt = self.scenario.plant_config.time_step
        contact = self._advance(move_time + 2 * dt, watch_contact=True)
        info = {}
        # The robot's controller (or the source's gripper driver) reports why it stopped short
        # (unreachable, joint limit, over-stretched): the transition is kept, flagged with that
        # reason. check_action refuses an over-stretching action first, with the same limit, so
        # the driver's own refusal is a safeguard; the source's transitions record the status
        # only then (their info stays as it was).
        status = self.station.controller_status(self.context)
        if self.station.has_robot:
            info["controller_status"] = status
        if status_word(status) in STOPPED:
            info["stopped"] = status
        settle_contact, settled = self.settle()
        contact |= settle_contact
        info.update(settled)
        next_state = self.observe()
        info["tracking_error"] = float(max(np.linalg.norm(next_state[-6:-3] - a[:3]),
                                           np.linalg.norm(next_state[-3:] - a[3:])))
        return Transition(state, a, next_state, bool(contact), True, info.get("stopped", ""), info)

    def settle(self, cap: float | None = None) -> tuple[bool, dict]:
        """Let the rope come to rest (quasi-static transitions); returns (contact, info).

        With ``settle_speed_threshold`` > 0: simulate at least ``settle_time``, then until the
        largest rope-point speed (each point's displacement over one ``contact_check_period``,
        divided by it) has stayed below the threshold for ``settle_quiet_time``, at most
        ``settle_time_max`` (or ``cap``) seconds. During the settle only, every rope bending
        joint and the first link's rotation get the damping ``settle_damping`` (0: the rope's
        own); the rope's parameters are restored afterwards, so the motion itself runs with
        the scenario's rope. With threshold 0: a fixed settle of ``settle_time``.

        info: ``settle_seconds`` (simulated), ``settle_capped`` (the cap ended it before the
        rope was at rest), ``settle_speed`` (the last measured largest point speed, m/s).
        """
        s = self.scenario
        if s.settle_speed_threshold <= 0:
            contact = self._advance(s.settle_time, watch_contact=True)
            return contact, {"settle_seconds": float(s.settle_time), "settle_capped": False,
                             "settle_speed": float("nan")}
        cap = s.settle_time_max if cap is None else cap
        period = s.contact_check_period
        t0 = self.context.get_time()
        t_min, t_cap = t0 + s.settle_time, t0 + max(cap, s.settle_time)
        quiet_needed = s.settle_quiet_time - 1e-9
        restore = self._set_settle_damping()
        contact, capped, quiet_since, speed = False, False, None, float("nan")
        x = self._rope_port.Eval(self.context).copy()
        try:
            while True:
                t = self.context.get_time()
                if t >= t_cap - 1e-9:
                    capped = True
                    break
                h = min(period, t_cap - t)
                self.simulator.AdvanceTo(t + h)
                if self._contact_port.Eval(self.context)[0] > 0.5:
                    contact = True
                y = self._rope_port.Eval(self.context).copy()
                speed = float(np.sqrt(((y - x).reshape(-1, 3) ** 2).sum(axis=1).max()) / h)
                x = y
                t = self.context.get_time()
                if speed >= s.settle_speed_threshold:
                    quiet_since = None
                    continue
                if quiet_since is None:
                    quiet_since = t - h
                if t >= t_min - 1e-9 and t - quiet_since >= quiet_needed:
                    break
        finally:
            restore()
        self._check_finite()
        return contact, {"settle_seconds": float(self.context.get_time() - t0),
                         "settle_capped": capped, "settle_speed": speed}

    def _set_settle_damping(self):
        """Set the settle damping in the context; returns the function that undoes it."""
        c = self.scenario.settle_damping
        if c <= 0:
            return lambda: None
        plant = self.station.plant
        pc = plant.GetMyMutableContextFromRoot(self.context)
        joints = list(self.station.rope.joints)
        first = self._first_link_joint()
        saved = [(j, j.GetDampingVector(pc).copy()) for j in joints + [first]]
        for j in joints:
            j.SetDampingVector(pc, np.full(j.num_velocities(), c))
        d = first.GetDampingVector(pc).copy()
        d[:3] = c  # angular part of the free joint: [w (3), v (3)]
        first.SetDampingVector(pc, d)

        def restore():
            pc_ = plant.GetMyMutableContextFromRoot(self.context)
            for j, v in saved:
                j.SetDampingVector(pc_, v)
        return restore

    def _first_link_joint(self):
        """The floating joint Drake gave the rope's first link at Finalize."""
        if getattr(self, "_first_joint", None) is None:
            plant = self.station.plant
            body = self.station.rope.links[0]
            from pydrake.multibody.tree import JointIndex

            for i in range(plant.num_joints()):
                j = plant.get_joint(JointIndex(i))
                if j.child_body().index() == body.index() and j.num_velocities() == 6:
                    self._first_joint = j
                    break
            else:
                raise RuntimeError("the rope's first link has no floating joint")
        return self._first_joint

    def _speed(self) -> float:
        s = self.scenario
        return s.robot.speed if s.robot is not None else s.grippers.speed

    def _advance(self, duration: float, watch_contact: bool = False) -> bool:
        """Simulate ``duration`` seconds; returns whether the rope touched anything but its
        holders at any of the sampled instants."""
        t_end = self.context.get_time() + duration
        contact = False
        period = self.scenario.contact_check_period if watch_contact else duration
        while self.context.get_time() < t_end - 1e-9:
            self.simulator.AdvanceTo(min(self.context.get_time() + period, t_end))
            if watch_contact and self._contact_port.Eval(self.context)[0] > 0.5:
                contact = True
        self._check_finite()
        return contact

    def _check_finite(self) -> None:
        x = self.station.plant.GetPositionsAndVelocities(
            self.station.plant.GetMyContextFromRoot(self.context))
        if not np.all(np.isfinite(x)) or np.abs(x).max() > 1e4:
            raise SimulationDiverged(f"{self.scenario.name}: simulation diverged at t={self.context.get_time():.2f} s")

    def sample_random_action(self, rng: np.random.Generator, previous=None):
        """A random action as in the original data collection: each gripper moves by a
        displacement of length U[0, max_displacement] in a direction uniform on the sphere;
        with probability ``repeat_probability`` the previous displacement is repeated (the shared
        rule, :func:`focus_drake.env.random_action`).

        Returns (action, displacement) where displacement (6,) is what ``previous`` takes."""
        ra = self.scenario.random_actions
        start = self.gripper_positions
        return random_action(rng, previous, ra.repeat_probability,
                             draw=lambda r: random_displacements(r, 1, ra.max_displacement)[0],
                             to_action=lambda disp: start + disp)


    # --- tasks and planning -------------------------------------------------------------
    def tasks(self) -> list[RopeTask]:
        """The scenario's start/goal pairs."""
        return [RopeTask(t.name, tuple(t.left_start), tuple(t.right_start), tuple(t.goal))
                for t in self.scenario.tasks]

    def reset_random(self, rng: np.random.Generator) -> np.ndarray:
        """The start of a random data-collection trajectory: the scene's reset state (the rope
        settles to the same sagging shape; trajectories differ by their random actions, as in
        the original data collection). ``rng`` is accepted for the environment protocol."""
        del rng
        return self.reset()

    def reset_to_task(self, task: RopeTask) -> np.ndarray:
        return self.reset(task.left_start, task.right_start)

    def scene_voxels(self, resolution: float = 0.025, margin: float = 0.45):
        """Occupancy grid of the static scene around the workspace (cached on disk)."""
        if getattr(self, "_scene_voxels", None) is None:
            from focus_drake.scene_geometry import voxelize_plant

            lo = np.asarray(self.scenario.workspace.lower, float) - margin
            hi = np.asarray(self.scenario.workspace.upper, float) + margin
            st = self.station
            self._scene_voxels = voxelize_plant(st.plant, st.scene_graph, lo, hi, resolution,
                                                include_halfspaces=False)
        return self._scene_voxels

    def planning_problem(self, max_steps: int = 1):
        """Feasibility, action sampler and projections for the planner in this scene."""
        from focus_drake.planning.problem import PlanningProblem
        from focus_drake.planning.sampling import (
            default_projection, make_box_target_sampler, make_displacement_sampler,
            per_point_max_norm,
        )
        from focus_drake.rope.planning import make_rope_feasibility, rope_target_box

        s = self.scenario
        grid = self.scene_voxels()
        point_in_obstacle = None
        if grid.occupancy.any():
            # A gripper must keep its radius clear of obstacles: test the point and six
            # offsets at the gripper radius (cheap, and catches grazing contacts).
            offsets = np.vstack([np.zeros(3), 0.02 * np.vstack([np.eye(3), -np.eye(3)])])

            from focus_drake.voxel_kernels import any_occupied_near

            def point_in_obstacle(points):
                # Compiled; the same answer as grid.occupied_at over points + offsets.
                return any_occupied_near(grid, points, offsets)
        lower, upper = rope_target_box(s.workspace.lower, s.workspace.upper)
        return PlanningProblem(
            feasible=make_rope_feasibility(s.workspace.lower, s.workspace.upper,
                                           s.max_stretch_ratio * s.rope.length,
                                           point_in_obstacle=point_in_obstacle,
                                           reachable=self._reachable),
            sample_actions=make_displacement_sampler(self.domain, s.random_actions.max_displacement,
                                                     max_steps),
            projection=default_projection(self.domain),
            sample_target=make_box_target_sampler(lower, upper),
            action_norm=per_point_max_norm,
        )


def random_displacements(rng: np.random.Generator, n: int, max_displacement: float) -> np.ndarray:
    """(n, 6): per gripper a direction uniform on the sphere (normalised Gaussian) times a
    length uniform in [0, max_displacement]."""
    d = rng.standard_normal((n, 2, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    lengths = rng.uniform(0.0, max_displacement, size=(n, 2, 1))
    return (d * lengths).reshape(n, 6)
