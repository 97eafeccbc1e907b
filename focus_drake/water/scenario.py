"""Typed scenario for the watering scenes (``diagrams/source_watering.yaml``, ``target_watering.yaml``).

Loaded with ``pydrake.common.yaml.yaml_load_typed``; unknown fields and bad values fail with the
file and field named. Units: metres, seconds, radians, kilograms.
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


def _check(cond: bool, source: str, fieldname: str, message: str) -> None:
    if not cond:
        from focus_drake.errors import ScenarioError

        raise ScenarioError(f"{source}: field '{fieldname}' {message}")


def validate_scenario(s: WateringScenario, source: str = "scenario") -> WateringScenario:
    """Raise ValueError naming the field if a value is out of range; returns ``s``."""
    pos = lambda v: v > 0  # noqa: E731
    _check(pos(s.time_step), source, "time_step", f"must be > 0, got {s.time_step}")
    c = s.control
    _check(c.ticks_per_action >= 1, source, "control.ticks_per_action", "must be >= 1")
    _check(pos(c.tick_period), source, "control.tick_period", "must be > 0")
    ratio = c.tick_period / s.time_step
    _check(abs(ratio - round(ratio)) < 1e-9, source, "control.tick_period",
           f"must be a multiple of time_step {s.time_step}, got {c.tick_period}")
    for name in ("k_pos", "k_angle", "kp_translation", "kd_translation", "kp_tilt", "kd_tilt"):
        _check(getattr(c, name) >= 0, source, f"control.{name}", "must be >= 0")
    for prefix, box in (("container", s.container), ("target", s.target)):
        for name in ("width", "depth", "height", "wall_thickness"):
            _check(pos(getattr(box, name)), source, f"{prefix}.{name}", "must be > 0")
    _check(pos(s.container.mass), source, "container.mass", "must be > 0")
    _check(len(s.container.initial_position) == 3, source, "container.initial_position", "needs 3 numbers")
    _check(len(s.container.initial_jitter_xy) == 2, source, "container.initial_jitter_xy", "needs 2 numbers")
    _check(len(s.target.position) == 3, source, "target.position", "needs 3 numbers")
    w = s.water
    _check(0 < w.fill_height < s.container.height, source, "water.fill_height",
           f"must be in (0, container.height={s.container.height}), got {w.fill_height}")
    _check(w.viscosity >= 0 and pos(w.viscosity_ref), source, "water.viscosity", "must be >= 0 (viscosity_ref > 0)")
    _check(pos(w.discharge_coefficient), source, "water.discharge_coefficient", "must be > 0")
    _check(0 <= w.splash_fraction <= 1, source, "water.splash_fraction", "must be in [0, 1]")
    for name in ("x", "y", "angle"):
        r = getattr(s.workspace, name)
        _check(len(r) == 2 and r[0] < r[1], source, f"workspace.{name}", f"must be [min, max], got {r}")
    ra = s.random_actions
    _check(0 <= ra.repeat_probability <= 1, source, "random_actions.repeat_probability", "must be in [0, 1]")
    _check(ra.actions_per_trajectory >= 1, source, "random_actions.actions_per_trajectory", "must be >= 1")
    _check(s.domain == "water", source, "domain", f"must be 'water' for a watering scenario, got '{s.domain}'")
    _check(len(s.distance_weights) == 5, source, "distance_weights", "needs 5 numbers (x, y, angle, control, target)")
    pl = s.planning
    for name in ("max_displacement_xy", "max_delta_angle", "angle_scale", "volume_scale"):
        _check(pos(getattr(pl, name)), source, f"planning.{name}", "must be > 0")
    names = set()
    for i, t in enumerate(s.tasks):
        where = f"tasks[{i}]"
        _check(t.name not in names, source, f"{where}.name", f"'{t.name}' is used twice")
        names.add(t.name)
        _check(len(t.container_start) == 2, source, f"{where}.container_start", "needs 2 numbers [x, y]")
        if len(t.container_start) == 2:
            x, y = t.container_start
            ws = s.workspace
            _check(ws.x[0] <= x <= ws.x[1] and ws.y[0] <= y <= ws.y[1], source,
                   f"{where}.container_start", f"{t.container_start} is outside the workspace")
        _check(t.target_position is None or len(t.target_position) == 3, source,
               f"{where}.target_position", "needs 3 numbers [x, y, z] (or omit it)")
        _check(len(t.goal) == 2 and 0 < t.goal[0] <= 1 and 0 <= t.goal[1] < 1, source, f"{where}.goal",
               f"must be [min_target_fraction in (0, 1], max_spilled_fraction in [0, 1)], got {t.goal}")
    if s.plant is not None:
        p = s.plant
        _check(len(p.offset_xy) == 2, source, "plant.offset_xy", "needs 2 numbers")
        for name in ("stem_height", "stem_radius", "leaf_length", "leaf_width", "leaf_thickness"):
            _check(pos(getattr(p, name)), source, f"plant.{name}", "must be > 0")
        _check(p.leaf_count >= 0, source, "plant.leaf_count", "must be >= 0")
        lo, hi = (p.leaf_height_fraction + [None, None])[:2]
        _check(len(p.leaf_height_fraction) == 2 and 0 < lo <= hi <= 1, source,
               "plant.leaf_height_fraction", "must be [lo, hi] with 0 < lo <= hi <= 1")
    from focus_drake.scenario_checks import check_water

    check_water(s, source)
    return s


def load_watering_scenario(path: "str | Path", text: str | None = None) -> WateringScenario:
    """Load a watering scenario from a YAML file or a shipped name ("source_watering"), or
    from ``text`` (then ``path`` only names it in errors). Unknown fields and wrong types are
    reported with the file and the dotted field name (focus_drake.scenario.load_yaml_typed)."""
    from focus_drake.scenario import load_yaml_typed

    scenario = load_yaml_typed(WateringScenario, path, text)
    return validate_scenario(scenario, str(path))


def scenario_to_dict(s: WateringScenario) -> dict:
    return dataclasses.asdict(s)
