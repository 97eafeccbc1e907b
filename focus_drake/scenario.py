"""Scenario files: typed dataclasses loaded from the YAML files in ``diagrams/``.

A scenario is the experiment: plant configuration, rope parameters, grippers (or robot),
obstacles, workspace, settling (quasi-static transitions), random-action parameters and the random seed. It is loaded
with pydrake's ``yaml_load_typed`` after a pass that names the offending field of any unknown
key or wrong type, and then checked for values that make no physical sense::

    scenario = load_scenario("diagrams/source_rope.yaml")
    scenario = load_scenario("source_rope")           # a shipped scenario, by name

Errors are ``ScenarioError`` (a ``ValueError``) with the file and the dotted field name, e.g.
``diagrams/x.yaml: rope.length: must be > 0, got -0.8``.
"""



import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import yaml
from pydrake.common.yaml import yaml_load_typed
from pydrake.multibody.plant import MultibodyPlantConfig

from focus_drake.errors import ScenarioError, UserError  # noqa: F401 - ScenarioError lives in errors
from focus_drake.paths import resolve_scenario_path


def _plant_config_default() -> MultibodyPlantConfig:
    return MultibodyPlantConfig(
        time_step=0.01, discrete_contact_approximation="lagged", contact_model="point",
        penetration_allowance=0.002,
    )


@dataclass
class RopeConfig:
    """A rope discretised as ``num_points`` points joined by ``num_points - 1`` capsule links.

    Units: metres, kilograms, N*m/rad (stiffness), N*m*s/rad (damping).
    """

    num_points: int = 25
    length: float = 0.8
    radius: float = 0.01
    mass: float = 0.2
    joint_damping: float = 0.01
    bending_stiffness: float = 0.0
    friction: float = 0.5
    # Rope links closer than this many links apart never collide with each other.
    collision_filter_neighbours: int = 2


@dataclass
class GrippersConfig:
    """Two floating grippers (3 translational DOF each, PD-tracked, gravity off)."""

    left_initial: list[float] = field(default_factory=lambda: [0.0, 0.25, 1.0])
    right_initial: list[float] = field(default_factory=lambda: [0.0, -0.25, 1.0])
    radius: float = 0.02
    mass: float = 0.5
    kp: float = 4000.0
    kd: float = 200.0
    speed: float = 0.1


@dataclass
class WorkspaceConfig:
    """Axis-aligned box the grippers must stay in (metres, world frame)."""

    lower: list[float] = field(default_factory=lambda: [-0.5, -0.7, 0.4])
    upper: list[float] = field(default_factory=lambda: [0.5, 0.7, 1.4])


@dataclass
class ObstacleConfig:
    """A static primitive welded to the world: shape "box" (size = [x, y, z] full extents),
    "cylinder" (size = [radius, length]) or "sphere" (size = [radius])."""

    name: str = "obstacle"
    shape: str = "box"
    size: list[float] = field(default_factory=lambda: [0.1, 0.1, 0.1])
    xyz: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    friction: float = 0.5


@dataclass
class RobotConfig:
    """The dual-arm robot holding the rope (target scene): models/robot/dual_arm.urdf, its joint
    gains in focus_drake.rope.robot. ``q_initial`` (16 joint angles, rad) seeds the IK that places the
    tools at the start positions; empty means the robot's nominal configuration."""

    speed: float = 0.1
    q_initial: list[float] = field(default_factory=list)


@dataclass
class RandomActionConfig:
    """Random actions as in the original data collection."""

    max_displacement: float = 0.10
    repeat_probability: float = 0.7
    actions_per_trajectory: int = 100
    max_resamples: int = 200


@dataclass
class StartGoalConfig:
    """A task: start gripper positions and the goal point for the rope's middle."""

    name: str = "task"
    left_start: list[float] = field(default_factory=lambda: [0.0, 0.25, 1.0])
    right_start: list[float] = field(default_factory=lambda: [0.0, -0.25, 1.0])
    goal: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.7])


@dataclass
class Scenario:
    """One rope scene: what to build and how to run it."""

    name: str = "source_rope"
    domain: str = "rope"
    plant_config: MultibodyPlantConfig = field(default_factory=_plant_config_default)
    rope: RopeConfig = field(default_factory=RopeConfig)
    grippers: GrippersConfig = field(default_factory=GrippersConfig)
    robot: Optional[RobotConfig] = None
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    obstacles: list[ObstacleConfig] = field(default_factory=list)
    # Extra model files (SDF/URDF, package:// URIs allowed) welded into the scene.
    model_files: list[str] = field(default_factory=list)
    # An action is refused if the grippers would end further apart than this fraction of the
    # rope length.
    max_stretch_ratio: float = 0.97
    # Quasi-static transitions: after each motion the rope settles until it is at rest.
    # settle_time (s): the minimum settle; the whole (fixed) settle if settle_speed_threshold is 0.
    settle_time: float = 0.3
    # The settle ends once the largest rope-point speed (m/s, averaged over each
    # contact_check_period) has stayed below this for settle_quiet_time (s) after settle_time;
    # 0 = a fixed settle of settle_time.
    settle_speed_threshold: float = 0.003
    settle_quiet_time: float = 0.1
    # Cap on the settle (s); a transition that hits it is flagged (info["settle_capped"]).
    settle_time_max: float = 4.0
    # Joint damping (N m s/rad) of every rope bending joint and of the first link's rotation
    # during the settle only (the motion keeps rope.joint_damping); 0 = the rope's own damping.
    # The rest configuration in free space does not depend on damping; see docs/physics.md.
    settle_damping: float = 0.3
    # How often (seconds of simulated time) the rope-contact flag is sampled during an action.
    contact_check_period: float = 0.02
    random_actions: RandomActionConfig = field(default_factory=RandomActionConfig)
    tasks: list[StartGoalConfig] = field(default_factory=list)
    seed: int = 0


# --- loading ------------------------------------------------------------------------------

_SCALAR_TYPES = {float: (int, float), int: (int,), str: (str,), bool: (bool,)}


def _check_types(schema, data, where: str, source: str) -> None:
    """Walk YAML data against a dataclass schema; raise naming the first bad field."""
    if not dataclasses.is_dataclass(schema):
        return
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: {where or 'top level'}: expected a mapping, got {data!r}")
    hints = typing.get_type_hints(schema)
    names = [f.name for f in dataclasses.fields(schema)]
    for key, value in data.items():
        path = f"{where}.{key}" if where else str(key)
        if key not in names:
            raise ScenarioError(f"{source}: {path}: unknown field (known fields: {', '.join(names)})")
        _check_value(hints[key], value, path, source)


def _check_value(hint, value, path: str, source: str) -> None:
    origin = typing.get_origin(hint)
    if origin is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return
        return _check_value(args[0], value, path, source)
    if origin is list:
        if not isinstance(value, list):
            raise ScenarioError(f"{source}: {path}: expected a list, got {value!r}")
        (item,) = typing.get_args(hint)
        for i, v in enumerate(value):
            _check_value(item, v, f"{path}[{i}]", source)
        return
    if hint is float:
        from focus_drake.scenario_checks import check_number, yaml_number

        # Read numbers as Drake's YAML reader does: "2e-3" is a number (PyYAML says str).
        number = yaml_number(value)
        if number is None:
            raise ScenarioError(f"{source}: {path}: expected float, got {type(value).__name__} {value!r}")
        check_number(number, path, source)
        return
    if hint in _SCALAR_TYPES:
        ok = isinstance(value, _SCALAR_TYPES[hint]) and not (hint is not bool and isinstance(value, bool))
        if not ok:
            raise ScenarioError(
                f"{source}: {path}: expected {hint.__name__}, got {type(value).__name__} {value!r}")
        return
    if dataclasses.is_dataclass(hint):
        _check_types(hint, value, path, source)
    elif hasattr(hint, "__fields__"):
        # Drake's own config classes (MultibodyPlantConfig) list their fields in __fields__.
        if not isinstance(value, dict):
            raise ScenarioError(f"{source}: {path}: expected a mapping, got {value!r}")
        fields = {f.name: f.type for f in hint.__fields__}
        for key, item in value.items():
            if key not in fields:
                raise ScenarioError(f"{source}: {path}.{key}: unknown field (known fields: "
                                    f"{', '.join(fields)})")
            _check_value(fields[key], item, f"{path}.{key}", source)


def _positive(source, path, value, strict=True):
    if (value <= 0) if strict else (value < 0):
        raise ScenarioError(f"{source}: {path}: must be {'>' if strict else '>='} 0, got {value}")


def _vec3(source, path, value):
    if len(value) != 3:
        raise ScenarioError(f"{source}: {path}: expected 3 numbers [x, y, z], got {value}")


def validate_scenario(s: Scenario, source: str = "scenario") -> Scenario:
    """Raise ScenarioError naming the field of the first physically meaningless value."""
    r = s.rope
    if r.num_points < 3:
        raise ScenarioError(f"{source}: rope.num_points: need at least 3, got {r.num_points}")
    for name in ("length", "radius", "mass"):
        _positive(source, f"rope.{name}", getattr(r, name))
    for name in ("joint_damping", "bending_stiffness", "friction"):
        _positive(source, f"rope.{name}", getattr(r, name), strict=False)
    if r.collision_filter_neighbours < 1:
        raise ScenarioError(f"{source}: rope.collision_filter_neighbours: must be >= 1")
    g = s.grippers
    _vec3(source, "grippers.left_initial", g.left_initial)
    _vec3(source, "grippers.right_initial", g.right_initial)
    for name in ("radius", "mass", "kp", "kd", "speed"):
        _positive(source, f"grippers.{name}", getattr(g, name))
    _vec3(source, "workspace.lower", s.workspace.lower)
    _vec3(source, "workspace.upper", s.workspace.upper)
    if any(lo >= hi for lo, hi in zip(s.workspace.lower, s.workspace.upper)):
        raise ScenarioError(f"{source}: workspace: lower {s.workspace.lower} must be below upper "
                            f"{s.workspace.upper} on every axis")
    sizes = {"box": 3, "cylinder": 2, "sphere": 1}
    for i, o in enumerate(s.obstacles):
        path = f"obstacles[{i}]"
        if o.shape not in sizes:
            raise ScenarioError(f"{source}: {path}.shape: unknown shape '{o.shape}' (box, cylinder, sphere)")
        if len(o.size) != sizes[o.shape] or any(v <= 0 for v in o.size):
            raise ScenarioError(f"{source}: {path}.size: a {o.shape} needs {sizes[o.shape]} positive "
                                f"numbers, got {o.size}")
        _vec3(source, f"{path}.xyz", o.xyz)
        _vec3(source, f"{path}.rpy_deg", o.rpy_deg)
    _positive(source, "plant_config.time_step", s.plant_config.time_step)
    if s.plant_config.discrete_contact_approximation not in ("lagged", "similar", "sap"):
        raise ScenarioError(f"{source}: plant_config.discrete_contact_approximation: the rope needs "
                            f"SAP ('lagged' or 'similar'), got "
                            f"'{s.plant_config.discrete_contact_approximation}'")
    _positive(source, "settle_time", s.settle_time, strict=False)
    _positive(source, "settle_speed_threshold", s.settle_speed_threshold, strict=False)
    _positive(source, "settle_quiet_time", s.settle_quiet_time, strict=False)
    if s.settle_speed_threshold > 0 and not s.settle_time_max >= max(s.settle_time, 1e-9):
        raise ScenarioError(f"{source}: settle_time_max: must be > 0 and >= settle_time "
                            f"({s.settle_time}), got {s.settle_time_max}")
    if s.settle_damping != 0 and not s.settle_damping >= r.joint_damping:
        raise ScenarioError(f"{source}: settle_damping: must be 0 (the rope's own damping) or >= "
                            f"rope.joint_damping ({r.joint_damping}), got {s.settle_damping}")
    _positive(source, "contact_check_period", s.contact_check_period)
    if not 0 < s.max_stretch_ratio <= 1.2:
        raise ScenarioError(f"{source}: max_stretch_ratio: must be in (0, 1.2], got {s.max_stretch_ratio}")
    ra = s.random_actions
    _positive(source, "random_actions.max_displacement", ra.max_displacement)
    if not 0 <= ra.repeat_probability <= 1:
        raise ScenarioError(f"{source}: random_actions.repeat_probability: must be in [0, 1]")
    if ra.actions_per_trajectory < 1:
        raise ScenarioError(f"{source}: random_actions.actions_per_trajectory: must be >= 1")
    for i, t in enumerate(s.tasks):
        for name in ("left_start", "right_start", "goal"):
            _vec3(source, f"tasks[{i}].{name}", getattr(t, name))
    from focus_drake.scenario_checks import check_rope

    check_rope(s, source)
    return s


def load_yaml_typed(schema, path, text=None):
    """Load ``path`` (or ``text``) into the dataclass ``schema`` with field-naming errors."""
    from focus_drake.scenario_checks import parse_mapping, read_scenario_text

    source = str(path)
    if text is None:
        path, text = read_scenario_text(path)
        source = str(path)
    raw = parse_mapping(text, source)
    _check_types(schema, raw, "", source)
    try:
        return yaml_load_typed(schema=schema, data=text)
    except Exception as exc:  # noqa: BLE001 - add the file name to Drake's message
        raise ScenarioError(f"{source}: {exc}") from None


def load_scenario(path, text=None) -> Scenario:
    """Load and check a rope scenario (a path, or the name of a shipped scenario)."""
    scenario = load_yaml_typed(Scenario, path, text)
    return validate_scenario(scenario, str(path))


def scenario_to_yaml(scenario) -> str:
    """The scenario as YAML (saved next to every dataset and run)."""
    from pydrake.common.yaml import yaml_dump_typed

    return yaml_dump_typed(scenario)
