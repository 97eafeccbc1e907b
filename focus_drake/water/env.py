"""The watering :class:`~focus_drake.env.Environment`: source and target pouring scenes.

An action is a target (x, y, angle) for the controlled container; z is held at its initial
height. It is followed for ``control.ticks_per_action`` ticks of ``control.tick_period`` s
(defaults 80 x 0.05 s = 4 s of simulated time) by the paper's proportional controller, the
station's :class:`~focus_drake.water.systems.pour_controller.PourController` (a LeafSystem:
``step`` sets the station's ``goal`` input and advances the simulator), applied to the
commanded pose: over each tick the command relaxes exactly as ``dq/dt = k (q* - q)``
(``k_pos`` 1.5 1/s for x and y, ``k_angle`` 2.0 1/s for the tilt), with the matching
feed-forward velocity; the joint PD servos of the plant track that command. ``step`` advances
one tick at a time (``AdvanceTo`` per tick) to run the per-tick checks: plant contact, the
``tick_callback`` and the tracking error against the controller's latched command. The plant and
the water model step at ``time_step`` (0.025 s: SAP treats the PD servos implicitly, and 0.01 s
gave the same states within about 3e-3 at half the speed). After 4 s the remaining position
error of a move is ``e^-6`` (0.25%) of its size and of a tilt ``e^-8``. Contact with the plant is
checked at every tick (20 Hz).

A transition's ``contact`` flag (the D_ST label: True = not in D_ST) is set when the container
touched the plant at any tick of the action, or when any water (more than 1e-6 of the initial
volume) was poured onto the plant.

For planning and the online loop (:mod:`focus_drake.runs.online`) the environment lists the
scenario's ``tasks`` (:class:`WaterTask`: container start (x, y), target-container position,
goal (min target fraction, max spilled fraction)), resets to them (``reset_to_task``; a task
that moves the target container gets its own diagram, built once) and describes the planning
problem (``planning_problem``: action sampler around the current pose, workspace feasibility,
the (x, y, angle, target volume) projection and its target sampler).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pydrake.systems.analysis import Simulator

from focus_drake.env import Environment, Transition, random_action, uniform_in_box
from focus_drake.water.domain import water_domain
from focus_drake.water.planning import make_water_planning_problem
from focus_drake.water.scenario import WateringScenario, load_watering_scenario
from focus_drake.water.station import build_watering_diagram
from focus_drake.water.water_model import CONTROL, ON_PLANT, SPILLED, TARGET

if TYPE_CHECKING:  # annotations only
    from pydrake.geometry import Meshcat

POUR_ON_PLANT_THRESHOLD = 1e-6  # fraction of the initial volume


def _position_key(position) -> tuple:
    """A target-container position as a dictionary key (rounded to 1 nm)."""
    return tuple(round(float(v), 9) for v in position)


@dataclass(frozen=True)
class WaterTask:
    """A start/goal pair (from the scenario's ``tasks``; see WaterTaskConfig).

    ``goal`` = (min fraction of the initial volume in the target, max fraction spilled), the
    form :class:`~focus_drake.water.domain.WaterDomain` takes.
    """

    name: str
    container_start: tuple  # (x, y) m
    target_position: tuple  # (x, y, z) m
    goal: tuple = (0.75, 0.02)


class WaterEnvironment(Environment):
    """A watering scene driven by (x, y, angle) targets (see module docstring).

    Args:
        scenario: a scenario file path, a shipped scenario name ("source_watering"), or a
            :class:`WateringScenario`.
        meshcat: optional pydrake Meshcat to visualise into.
    """

    @classmethod
    def domain_for(cls, scenario):
        return water_domain(scenario.distance_weights)

    def __init__(self, scenario: str | Path | WateringScenario, meshcat: Meshcat | None = None):
        self.scenario = scenario if isinstance(scenario, WateringScenario) else load_watering_scenario(scenario)
        s = self.scenario
        self.domain = self.domain_for(s)
        self.meshcat = meshcat
        # One built diagram per target-container position (tasks may move the target, which is
        # welded to the world, so moving it means another diagram; each is built once).
        self._built = {}
        self._use_target(s.target.position)
        # Called as tick_callback(env) after every controller tick (e.g. to animate the water).
        self.tick_callback = None
        self.reset()

    def _use_target(self, position) -> None:
        """Switch to the diagram whose target container (and plant) sits at ``position``."""
        key = _position_key(position)
        if getattr(self, "_target_key", None) == key:
            return
        if key not in self._built:
            scenario = self.scenario
            if key != _position_key(scenario.target.position):
                scenario = copy.deepcopy(scenario)
                scenario.target.position = list(key)
            scene = build_watering_diagram(scenario, meshcat=self.meshcat)
            simulator = Simulator(scene.diagram)
            self._built[key] = (scene, simulator)
        scene, simulator = self._built[key]
        self._target_key = key
        self.scene = scene
        self.station = scene  # the name the collector and viz helpers use
        self._simulator = simulator
        self._context = simulator.get_mutable_context()
        self._plant_context = scene.plant.GetMyMutableContextFromRoot(self._context)
        d = scene.diagram
        self._goal_port = d.GetInputPort("goal")
        self._state_port = d.GetOutputPort("container_state")
        self._water_port = d.GetOutputPort("water_volumes")
        self._query_port = d.GetOutputPort("query_object")
        self._target_position = np.asarray(key, dtype=float)

    # -- Environment API ----------------------------------------------------------------
    def reset(self, state_seed: int | None = None, container_xy=None, target_position=None) -> np.ndarray:
        """Container upright at its initial pose (or at ``container_xy``; x, y jittered if
        ``state_seed`` is given), full; target and spilled empty; time 0. The target container
        is at the scenario's position unless ``target_position`` (x, y, z) is given."""
        self._use_target(self.scenario.target.position if target_position is None else target_position)
        c = self.scenario.container
        q = np.array([*c.initial_position, c.initial_angle], dtype=float)
        if container_xy is not None:
            q[:2] = np.asarray(container_xy, dtype=float).reshape(2)
        if state_seed is not None:
            rng = np.random.default_rng(state_seed)
            q[:2] += rng.uniform(-1.0, 1.0, 2) * np.asarray(c.initial_jitter_xy)
            q[:2] = self._clip_to_workspace(q[:2], q[3])[:2]
        self._context.SetTime(0.0)
        self.scene.SetContainerPose(self._context, q)  # at rest, full, the controller's command q
        self._goal_port.FixValue(self._context, q)  # hold there until the first action
        self._simulator.Initialize()
        return self.observe()

    def reset_random(self, rng: np.random.Generator) -> np.ndarray:
        """The start of a random data-collection trajectory: ``reset`` with the container's
        x, y jittered by the scenario's ``initial_jitter_xy`` (the seed drawn from ``rng``)."""
        return self.reset(state_seed=int(rng.integers(2**31)))

    def observe(self) -> np.ndarray:
        x = self._state_port.Eval(self._context)
        vol = self._water_port.Eval(self._context) / self.scene.initial_volume
        return np.r_[x[:4], self._target_position, vol[CONTROL], vol[TARGET]]

    def volumes(self) -> np.ndarray:
        """[control, target, spilled, on_plant] as fractions of the initial volume."""
        return self._water_port.Eval(self._context) / self.scene.initial_volume

    def check_action(self, action) -> tuple[bool, str]:
        a = np.asarray(action, dtype=float)
        if a.shape != (3,):
            return False, f"action must have shape (3,) = (x, y, angle), got {a.shape}"
        if not np.all(np.isfinite(a)):
            return False, f"action has non-finite entries: {a}"
        ws = self.scenario.workspace
        for value, name, (lo, hi) in zip(a, ("x", "y", "angle"), (ws.x, ws.y, ws.angle)):
            if not lo <= value <= hi:
                return False, f"action {name}={value:.4f} outside the workspace [{lo}, {hi}]"
        return True, ""

    def step(self, action) -> Transition:
        state = self.observe()
        a = np.asarray(action, dtype=float).reshape(-1)
        ok, reason = self.check_action(a)
        if not ok:
            return Transition(state, a, state.copy(), False, False, reason)
        ctrl = self.scenario.control
        # z is held: the goal's z is the command's (the controller's z gain is 0).
        self._goal_port.FixValue(self._context, np.array([a[0], a[1], self.command()[2], a[2]]))
        on_plant_before = self._water_port.Eval(self._context)[ON_PLANT]
        plant_contact = False
        max_tracking = 0.0
        for _ in range(ctrl.ticks_per_action):
            self._simulator.AdvanceTo(self._context.get_time() + ctrl.tick_period)
            if not plant_contact:
                plant_contact = self._touches_plant()
            if self.tick_callback is not None:
                self.tick_callback(self)
            # The controller has latched the command of the tick that just ended.
            max_tracking = max(max_tracking, float(np.abs(self._state_port.Eval(self._context)[:4]
                                                          - self.command()).max()))
        vol = self._water_port.Eval(self._context)
        poured_on_plant = (vol[ON_PLANT] - on_plant_before) / self.scene.initial_volume
        next_state = self.observe()
        contact = plant_contact or poured_on_plant > POUR_ON_PLANT_THRESHOLD
        info = {"plant_contact": plant_contact, "poured_on_plant_fraction": float(poured_on_plant),
                "spilled_fraction": float(vol[SPILLED] / self.scene.initial_volume),
                "tracking_error": max_tracking}
        return Transition(state, a, next_state, bool(contact), True, "", info)

    def sample_random_action(self, rng: np.random.Generator, previous=None) -> tuple[np.ndarray, np.ndarray]:
        """Returns (action, repeat_token) by the shared rule (:func:`focus_drake.env.random_action`):
        pass ``repeat_token`` back as ``previous`` next time (here it is the action itself, an
        absolute target).

        Repeats ``previous`` with the scenario's repeat probability (if it is still feasible);
        otherwise a target uniform over the workspace box (x, y, angle). (Bounded steps around
        the current pose were tried: they seldom reach the pouring tilts or the plant, so the
        data held almost no pours into the target and no plant interactions.)"""
        ra = self.scenario.random_actions
        ws = self.scenario.workspace
        lower, upper = (ws.x[0], ws.y[0], ws.angle[0]), (ws.x[1], ws.y[1], ws.angle[1])
        return random_action(rng, previous, ra.repeat_probability,
                             draw=lambda r: uniform_in_box(r, lower, upper),
                             can_repeat=lambda target: self.check_action(target)[0])

    # -- tasks and planning (the online loop's interface, see focus_drake.runs.online) ------------
    def tasks(self) -> list[WaterTask]:
        """The scenario's start/goal pairs."""
        default = tuple(float(v) for v in self.scenario.target.position)
        return [WaterTask(t.name, tuple(float(v) for v in t.container_start),
                          default if t.target_position is None else tuple(float(v) for v in t.target_position),
                          tuple(float(v) for v in t.goal))
                for t in self.scenario.tasks]

    def reset_to_task(self, task: WaterTask) -> np.ndarray:
        return self.reset(container_xy=task.container_start, target_position=task.target_position)

    def planning_problem(self, max_steps: int = 1):
        """Feasibility, action sampler, projection and target sampler for the RRT.

        * actions: (x, y) moved by a displacement of length U[0, planning.max_displacement_xy]
          in a uniform direction, the tilt by U[-max_delta_angle, max_delta_angle], clipped to
          the workspace; each applied for U{1..max_steps} model steps;
        * feasible: the action and the predicted pose inside the workspace box (the prediction
          with a 2 cm / 0.05 rad slack: the model is not exact), finite volumes;
        * projection: (x, y, angle * angle_scale, target volume * volume_scale), and random
          targets uniform in the workspace box times [0, 1] of target volume, so the tree also
          grows toward "more water in the target" rather than over poses only;
        * action_norm for shortcuts: max(|d xy|, |d angle| * max_displacement_xy /
          max_delta_angle), so that a sampled step has norm <= max_displacement_xy (m).
        """
        return make_water_planning_problem(self.scenario, max_steps)

    # -- helpers ------------------------------------------------------------------------
    def _clip_to_workspace(self, xy, angle) -> np.ndarray:
        ws = self.scenario.workspace
        return np.array([np.clip(xy[0], *ws.x), np.clip(xy[1], *ws.y), np.clip(angle, *ws.angle)])

    def _touches_plant(self) -> bool:
        ids = self.scene.plant_geometry_ids
        if not ids:
            return False
        query = self._query_port.Eval(self._context)
        for pair in query.ComputePointPairPenetration():
            if pair.id_A in ids or pair.id_B in ids:
                return True
        return False

    def command(self) -> np.ndarray:
        """The pour controller's latched command [x, y, z, theta] (m, rad): after a step (or
        a tick), the command of its last tick; after a reset, the start pose."""
        return self.scene.command(self._context)

    @property
    def simulator(self) -> Simulator:
        return self._simulator

    @property
    def context(self):
        return self._context
