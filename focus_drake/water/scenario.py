"""Typed scenario for the watering scenes (``diagrams/source_watering.yaml``, ``target_watering.yaml``).

Loaded with ``pydrake.common.yaml.yaml_load_typed`` after the type pass of
:func:`focus_drake.checks.scenarios.load_yaml_typed`, the same loader and the same one-line errors as
the rope's scenario (:mod:`focus_drake.rope.scenario`, :mod:`focus_drake.checks.fields`): an unknown
field, a wrong type or a value out of range fails with the file and the dotted field, e.g.
``bad.yaml: water.splash_fraction: must be in [0, 1], got 2.0``. Units: metres, seconds, radians,
kilograms.
"""


import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional




@dataclass
class ControlConfig:
    """The action follower and the PD joint servos.

    An action (x, y, angle) is followed for ``ticks_per_action`` ticks of ``tick_period`` s by a
    proportional controller: each tick the commanded pose moves by
    ``k * (target - commanded) * tick_period`` (k_pos for x, y; k_angle for the tilt), and the
    joints' PD servos (kp, kd per joint, SI units) track it.
    """

    ticks_per_action: int = 80
    tick_period: float = 0.05
    k_pos: float = 1.5
    k_angle: float = 2.0
    kp_translation: float = 400.0
    kd_translation: float = 40.0
    kp_tilt: float = 20.0
    kd_tilt: float = 1.0


@dataclass
class ContainerConfig:
    """The controlled container: an open box (inner dims), the pose of its inner-floor centre."""

    width: float = 0.10
    depth: float = 0.10
    height: float = 0.16
    wall_thickness: float = 0.005
    mass: float = 0.3
    initial_position: List[float] = field(default_factory=lambda: [0.05, 0.0, 0.25])
    initial_angle: float = 0.0
    # reset(state_seed) draws the initial x, y uniformly within +- these of initial_position.
    initial_jitter_xy: List[float] = field(default_factory=lambda: [0.05, 0.05])


@dataclass
class TargetConfig:
    """The static target container: inner-floor centre position and inner dimensions."""

    position: List[float] = field(default_factory=lambda: [0.40, 0.0, 0.0])
    width: float = 0.20
    depth: float = 0.20
    height: float = 0.12
    wall_thickness: float = 0.005


@dataclass
class PlantConfig:
    """A potted plant in the target container: a stem and flat box leaves near its top.

    ``offset_xy`` is the stem's position relative to the target's centre.
    """

    offset_xy: List[float] = field(default_factory=lambda: [0.04, 0.0])
    stem_height: float = 0.28
    stem_radius: float = 0.008
    leaf_count: int = 5
    leaf_length: float = 0.07
    leaf_width: float = 0.03
    leaf_thickness: float = 0.004
    leaf_height_fraction: List[float] = field(default_factory=lambda: [0.75, 1.0])


@dataclass
class WaterConfig:
    """Water model parameters (see focus_drake.water.water_model).

    ``fill_height``: initial level in the upright container, m (initial volume = W * D * fill).
    """

    fill_height: float = 0.08
    viscosity: float = 1.0
    viscosity_ref: float = 1.0
    discharge_coefficient: float = 0.6
    splash_fraction: float = 0.5


@dataclass
class WorkspaceConfig:
    """Allowed action targets: closed intervals [min, max]."""

    x: List[float] = field(default_factory=lambda: [-0.10, 0.45])
    y: List[float] = field(default_factory=lambda: [-0.15, 0.15])
    angle: List[float] = field(default_factory=lambda: [-0.3, 1.9])


@dataclass
class RandomActionConfig:
    """Random exploration: repeat the previous action with ``repeat_probability``; otherwise a
    new target uniform over the workspace box (x, y and angle). A trajectory is
    ``actions_per_trajectory`` actions from a full container (the container is usually empty
    after a few pours, so trajectories are shorter than the rope's 100); ``max_resamples`` is
    read by the collector (every sampled action is feasible here)."""

    repeat_probability: float = 0.7
    actions_per_trajectory: int = 20
    max_resamples: int = 200


@dataclass
class WaterTaskConfig:
    """A start/goal pair for planning and the online loop.

    ``container_start``: [x, y] of the controlled container at the start (upright, full; z
    from ``container.initial_position``). ``target_position``: [x, y, z] of the target
    container's inner-floor centre (and of the plant, which keeps its offset); None = the
    scenario's ``target.position``. ``goal``: [min fraction of the initial volume in the
    target, max fraction spilled] (paper: [0.75, 0.02]).
    """

    name: str = "task"
    container_start: list[float] = field(default_factory=lambda: [0.05, 0.0])
    target_position: Optional[list[float]] = None
    goal: list[float] = field(default_factory=lambda: [0.75, 0.02])


@dataclass
class PlanningConfig:
    """The planner's action sampler and projection (see WaterEnvironment.planning_problem).

    A candidate action moves the container's commanded (x, y) by a displacement of length
    U[0, ``max_displacement_xy``] m in a uniform direction, and its tilt by
    U[-``max_delta_angle``, ``max_delta_angle``] rad, clipped to the workspace. The RRT's
    nearest-neighbour projection is (x, y, angle * ``angle_scale``, target volume *
    ``volume_scale``): the volume axis makes pours a direction the tree can grow along.
    """

    max_displacement_xy: float = 0.15
    max_delta_angle: float = 0.9
    angle_scale: float = 0.2
    volume_scale: float = 0.5


@dataclass
class WateringScenario:
    """One watering scene. ``plant`` is None in the source scene."""

    name: str = "watering"
    domain: str = "water"  # read by focus_drake.runs.collect.make_environment
    time_step: float = 0.025
    seed: int = 0
    control: ControlConfig = field(default_factory=ControlConfig)
    container: ContainerConfig = field(default_factory=ContainerConfig)
    target: TargetConfig = field(default_factory=TargetConfig)
    plant: Optional[PlantConfig] = None
    water: WaterConfig = field(default_factory=WaterConfig)
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    random_actions: RandomActionConfig = field(default_factory=RandomActionConfig)
    # Weights of |d x|, |d y|, |d angle|, |d control volume|, |d target volume| (volumes as
    # fractions of the initial volume) in the model-error distance.
    distance_weights: List[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 0.5, 0.5])
    planning: PlanningConfig = field(default_factory=PlanningConfig)
    tasks: list[WaterTaskConfig] = field(default_factory=list)


def _field_rules() -> dict:
    """The range of every numeric field of a WateringScenario (see the rope's
    ``FIELD_RULES``: rules as focus_drake.checks.inputs'; a list of numbers: each number; "[]":
    each item of a list of blocks; None: any finite number of magnitude <= MAX_MAGNITUDE, the
    other rules on it in :func:`check_scenario_values`)."""
    import math

    from focus_drake.checks.fields import AT_LEAST_0, POSITIVE
    from focus_drake.checks.scenarios import (
        MAX_ACTIONS_PER_TRAJECTORY,
        MAX_LEAVES,
        MAX_TICKS_PER_ACTION,
    )
    from focus_drake.checks.fields import SEED_RULE

    box = ("width", "depth", "height", "wall_thickness")
    return {
        "time_step": POSITIVE, "seed": SEED_RULE,
        "control.ticks_per_action": (1, True, MAX_TICKS_PER_ACTION),
        "control.tick_period": POSITIVE,  # a multiple of time_step
        **{f"control.{n}": AT_LEAST_0 for n in ("k_pos", "k_angle", "kp_translation", "kd_translation",
                                                "kp_tilt", "kd_tilt")},
        **{f"container.{n}": POSITIVE for n in (*box, "mass")},
        "container.initial_position": None, "container.initial_angle": (-math.pi, True, math.pi),
        "container.initial_jitter_xy": AT_LEAST_0,
        "target.position": None, **{f"target.{n}": POSITIVE for n in box},
        "plant.offset_xy": None,
        **{f"plant.{n}": POSITIVE for n in ("stem_height", "stem_radius", "leaf_length", "leaf_width",
                                            "leaf_thickness")},
        "plant.leaf_count": (0, True, MAX_LEAVES),
        "plant.leaf_height_fraction": (0, False, 1),  # [lo, hi], lo <= hi
        "water.fill_height": POSITIVE,  # below container.height
        "water.viscosity": AT_LEAST_0, "water.viscosity_ref": POSITIVE,
        "water.discharge_coefficient": (0, False, 1), "water.splash_fraction": (0, True, 1),
        "workspace.x": None, "workspace.y": None, "workspace.angle": None,  # [min, max]
        "random_actions.repeat_probability": (0, True, 1),
        "random_actions.actions_per_trajectory": (1, True, MAX_ACTIONS_PER_TRAJECTORY),
        "random_actions.max_resamples": (1, True, MAX_ACTIONS_PER_TRAJECTORY),
        "distance_weights": AT_LEAST_0,  # not all 0
        **{f"planning.{n}": POSITIVE for n in ("max_displacement_xy", "max_delta_angle", "angle_scale",
                                               "volume_scale")},
        "tasks[].container_start": None,  # inside the workspace
        "tasks[].target_position": None, "tasks[].goal": None,  # goal: [fraction in, fraction spilled]
    }


def check_scenario_values(s: WateringScenario, source: str = "scenario") -> WateringScenario:
    """Raise ScenarioError naming the field if a value is out of range; returns ``s``. The same
    one-line style as the rope's (:mod:`focus_drake.checks.fields`):
    ``bad.yaml: water.splash_fraction: must be in [0, 1], got 2.0``."""
    from focus_drake.checks.fields import check_count, check_field_rules, require
    from focus_drake.checks.scenarios import check_water

    check_field_rules(s, _field_rules(), source)
    c = s.control
    ratio = c.tick_period / s.time_step
    require(abs(ratio - round(ratio)) < 1e-9, source, "control.tick_period",
            f"must be a multiple of time_step {s.time_step}, got {c.tick_period}")
    check_count(s.container.initial_position, 3, source, "container.initial_position", "numbers [x, y, z]")
    check_count(s.container.initial_jitter_xy, 2, source, "container.initial_jitter_xy", "numbers [x, y]")
    check_count(s.target.position, 3, source, "target.position", "numbers [x, y, z]")
    w = s.water
    require(w.fill_height < s.container.height, source, "water.fill_height",
            f"must be in (0, container.height = {s.container.height:g}), got {w.fill_height}")
    for name in ("x", "y", "angle"):
        r = getattr(s.workspace, name)
        require(len(r) == 2 and r[0] < r[1], source, f"workspace.{name}", f"must be [min, max], got {r}")
    require(s.domain == "water", source, "domain", f"must be 'water' for a watering scenario, got '{s.domain}'")
    check_count(s.distance_weights, 5, source, "distance_weights", "numbers (x, y, angle, control, target)")
    require(any(v > 0 for v in s.distance_weights), source, "distance_weights",
            f"at least one weight must be > 0, got {s.distance_weights}")
    names = set()
    for i, t in enumerate(s.tasks):
        where = f"tasks[{i}]"
        require(t.name not in names, source, f"{where}.name", f"'{t.name}' is used twice")
        names.add(t.name)
        check_count(t.container_start, 2, source, f"{where}.container_start", "numbers [x, y]")
        x, y = t.container_start
        ws = s.workspace
        require(ws.x[0] <= x <= ws.x[1] and ws.y[0] <= y <= ws.y[1], source, f"{where}.container_start",
                f"{t.container_start} is outside the workspace (x {ws.x}, y {ws.y})")
        if t.target_position is not None:
            check_count(t.target_position, 3, source, f"{where}.target_position", "numbers [x, y, z] (or omit it)")
        require(len(t.goal) == 2 and 0 < t.goal[0] <= 1 and 0 <= t.goal[1] < 1, source, f"{where}.goal",
                f"must be [min_target_fraction in (0, 1], max_spilled_fraction in [0, 1)], got {t.goal}")
    if s.plant is not None:
        p = s.plant
        check_count(p.offset_xy, 2, source, "plant.offset_xy", "numbers [x, y]")
        lo, hi = (p.leaf_height_fraction + [None, None])[:2]
        require(len(p.leaf_height_fraction) == 2 and 0 < lo <= hi <= 1, source, "plant.leaf_height_fraction",
                f"must be [lo, hi] with 0 < lo <= hi <= 1, got {p.leaf_height_fraction}")
    check_water(s, source)
    return s


def load_watering_scenario(path: "str | Path", text: str | None = None) -> WateringScenario:
    """Load a watering scenario from a YAML file or a shipped name ("source_watering"), or
    from ``text`` (then ``path`` only names it in errors). Unknown fields and wrong types are
    reported with the file and the dotted field name (focus_drake.checks.scenarios.load_yaml_typed)."""
    from focus_drake.checks.scenarios import load_yaml_typed

    scenario = load_yaml_typed(WateringScenario, path, text)
    return check_scenario_values(scenario, str(path))


def scenario_to_dict(s: WateringScenario) -> dict:
    return dataclasses.asdict(s)
