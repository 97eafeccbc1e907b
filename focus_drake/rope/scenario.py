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



from dataclasses import dataclass, field
from typing import Optional

from pydrake.multibody.plant import MultibodyPlantConfig

from focus_drake.checks.fields import (
    AT_LEAST_0,
    AT_LEAST_1,
    POSITIVE,
    check_choice,
    check_count,
    check_field_rules,
    require,
)
from focus_drake.errors import ScenarioError
from focus_drake.checks.scenarios import (
    MAX_ACTIONS_PER_TRAJECTORY,
    MAX_ROPE_POINTS,
    check_rope,
    load_yaml_typed,
)
from focus_drake.checks.fields import SEED_RULE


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
    # The static engine-bay model of a robot scene (SDF/URDF, package:// URIs allowed); None
    # (the field left out): the original mock-up, models/engine_bay/engine_bay.sdf. Left out of
    # the YAML dump when None, so the older scenarios keep their fingerprints.
    engine_bay: Optional[str] = None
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


# --- checks (the shared style of focus_drake.checks.fields) --------------------------------
# The range of every numeric field of a Scenario (rules as focus_drake.checks.inputs'; a list of
# numbers: each number; "[]": each item of a list of blocks; None: any finite number of
# magnitude <= MAX_MAGNITUDE, the other rules on it are in check_scenario_values / check_rope).
# tests/runs/test_scenario_field_ranges.py fails for a numeric field missing here.
FIELD_RULES = {
    "plant_config.time_step": POSITIVE,  # a discrete plant (SAP)
    "plant_config.penetration_allowance": POSITIVE,
    "plant_config.stiction_tolerance": POSITIVE,
    "plant_config.sap_near_rigid_threshold": AT_LEAST_0,
    "rope.num_points": (3, True, MAX_ROPE_POINTS),
    "rope.length": POSITIVE, "rope.radius": POSITIVE, "rope.mass": POSITIVE,
    "rope.joint_damping": AT_LEAST_0, "rope.bending_stiffness": AT_LEAST_0, "rope.friction": AT_LEAST_0,
    "rope.collision_filter_neighbours": AT_LEAST_1,
    "grippers.left_initial": None, "grippers.right_initial": None,  # 3 numbers inside the workspace
    "grippers.radius": POSITIVE, "grippers.mass": POSITIVE, "grippers.kp": POSITIVE,
    "grippers.kd": POSITIVE, "grippers.speed": POSITIVE,
    "robot.speed": POSITIVE,
    "robot.q_initial": None,  # none (the nominal posture) or one angle per joint, rad
    "workspace.lower": None, "workspace.upper": None,  # lower < upper on every axis
    "obstacles[].size": POSITIVE, "obstacles[].xyz": None, "obstacles[].rpy_deg": None,
    "obstacles[].friction": AT_LEAST_0,
    "max_stretch_ratio": (0, False, 1.2),
    "settle_time": AT_LEAST_0, "settle_speed_threshold": AT_LEAST_0, "settle_quiet_time": AT_LEAST_0,
    "settle_time_max": POSITIVE,  # and >= settle_time
    "settle_damping": AT_LEAST_0,  # 0 or >= rope.joint_damping
    "contact_check_period": POSITIVE,
    "random_actions.max_displacement": POSITIVE, "random_actions.repeat_probability": (0, True, 1),
    "random_actions.actions_per_trajectory": (1, True, MAX_ACTIONS_PER_TRAJECTORY),
    "random_actions.max_resamples": (1, True, MAX_ACTIONS_PER_TRAJECTORY),
    "tasks[].left_start": None, "tasks[].right_start": None, "tasks[].goal": None,  # inside the workspace
    "seed": SEED_RULE,
}
# Drake's names (MultibodyPlantConfig); the rope needs a discrete plant with SAP.
CONTACT_MODELS = ("point", "hydroelastic", "hydroelastic_with_fallback")
CONTACT_APPROXIMATIONS = ("lagged", "similar", "sap")
CONTACT_SURFACES = ("triangle", "polygon")


def _vec3(source, path, value):
    check_count(value, 3, source, path, "numbers [x, y, z]")


def check_scenario_values(s: Scenario, source: str = "scenario") -> Scenario:
    """Raise ScenarioError naming the field of the first physically meaningless value."""
    check_field_rules(s, FIELD_RULES, source)
    pc = s.plant_config
    check_choice("plant_config.contact_model", pc.contact_model, CONTACT_MODELS, source, ScenarioError)
    approximation = pc.discrete_contact_approximation
    require(approximation in CONTACT_APPROXIMATIONS, source, "plant_config.discrete_contact_approximation",
            f"the rope needs SAP ({', '.join(map(repr, CONTACT_APPROXIMATIONS))}), got '{approximation}'")
    check_choice("plant_config.contact_surface_representation", pc.contact_surface_representation,
                 CONTACT_SURFACES, source, ScenarioError)
    r = s.rope
    g = s.grippers
    _vec3(source, "grippers.left_initial", g.left_initial)
    _vec3(source, "grippers.right_initial", g.right_initial)
    if s.robot is not None and s.robot.q_initial:
        from focus_drake.rope.robot import NUM_JOINTS

        check_count(s.robot.q_initial, NUM_JOINTS, source, "robot.q_initial",
                    "joint angles (rad), or [] for the nominal posture")
    _vec3(source, "workspace.lower", s.workspace.lower)
    _vec3(source, "workspace.upper", s.workspace.upper)
    require(all(lo < hi for lo, hi in zip(s.workspace.lower, s.workspace.upper)), source, "workspace",
            f"lower {s.workspace.lower} must be below upper {s.workspace.upper} on every axis")
    sizes = {"box": 3, "cylinder": 2, "sphere": 1}
    for i, o in enumerate(s.obstacles):
        path = f"obstacles[{i}]"
        require(o.shape in sizes, source, f"{path}.shape", f"unknown shape '{o.shape}' (box, cylinder, sphere)")
        require(len(o.size) == sizes[o.shape], source, f"{path}.size",
                f"a {o.shape} needs {sizes[o.shape]} positive numbers, got {o.size}")
        _vec3(source, f"{path}.xyz", o.xyz)
        _vec3(source, f"{path}.rpy_deg", o.rpy_deg)
    require(s.settle_speed_threshold == 0 or s.settle_time_max >= max(s.settle_time, 1e-9), source,
            "settle_time_max", f"must be > 0 and >= settle_time ({s.settle_time}), got {s.settle_time_max}")
    require(s.settle_damping == 0 or s.settle_damping >= r.joint_damping, source, "settle_damping",
            f"must be 0 (the rope's own damping) or >= rope.joint_damping ({r.joint_damping}), "
            f"got {s.settle_damping}")
    for i, t in enumerate(s.tasks):
        for name in ("left_start", "right_start", "goal"):
            _vec3(source, f"tasks[{i}].{name}", getattr(t, name))
    if s.engine_bay is not None:
        require(s.robot is not None, source, "engine_bay",
                "an engine bay needs the robot scene (a 'robot' block); leave it out otherwise")
        require(bool(s.engine_bay.strip()), source, "engine_bay",
                "must name a model file (or be left out for models/engine_bay/engine_bay.sdf)")
    check_rope(s, source)
    return s


def load_scenario(path, text=None) -> Scenario:
    """Load and check a rope scenario (a path, or the name of a shipped scenario)."""
    scenario = load_yaml_typed(Scenario, path, text)
    return check_scenario_values(scenario, str(path))
